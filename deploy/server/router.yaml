# RouterConfig for `rag3dsg router --config /etc/rag3dsg/router.yaml` (deploy/server/setup.sh installs
# it once, with the names it was given; edit the lists and restart rag3dsg-router to admit others).
# The Zenoh JSON5 file: TLS-only listener, mutual TLS; its access control is replaced by the lists below.
zenoh_config: /opt/rag3dsg/src/deploy/server/router.json5
# Listen endpoints replacing the file's.
listen: ["tls/0.0.0.0:7447"]
# The router's CA, certificate and key (deploy/server/make_certs.py).
tls:
  root_ca: /srv/rag3dsg/certs/ca/ca.pem
  certificate: /srv/rag3dsg/certs/router-main/cert.pem
  private_key: /srv/rag3dsg/certs/router-main/key.pem
# Robots admitted, each only under rag3dsg/<name>/ (certificate common name robot:<name>).
robots: [scout]
# Backends that may follow every robot (backend:<name>).
backends: [server]
# Operators that may drive (operator:<name>).
operators: [alice]
