# ServeConfig for `rag3dsg serve --config /etc/rag3dsg/serve.yaml` (installed once by deploy/server/setup.sh;
# every other setting keeps its default: `rag3dsg serve --help-all` lists them, flags override this file).
# Runs: RUNS/<robot>/<UTC start>/ per robot session, RUNS/serve.json the service now.
runs: /srv/rag3dsg/runs
# Stream keys, KEY_DIR/<robot>.key: the same file as the robot's /etc/rag3dsg/stream.key.
key_dir: /srv/rag3dsg/keys
# Follow only robots whose key is there (an unsigned stream could be forged by anyone the router admits as that robot).
require_keys: true
source:
  # How long a robot may be away (Wi-Fi) before its run ends incomplete; it is backfilled in a new run when it returns.
  end_of_stream_timeout_s: 600.0
  # Through the local router, as backend:server.
  zenoh:
    mode: client
    connect: ["tls/localhost:7447"]
    multicast_scouting: false
    tls:
      root_ca: /srv/rag3dsg/certs/ca/ca.pem
      certificate: /srv/rag3dsg/certs/backend-server/cert.pem
      private_key: /srv/rag3dsg/certs/backend-server/key.pem
