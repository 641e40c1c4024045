#!/usr/bin/env bash
# Set up the GPU server from this repository: the backend in a venv, a small CA and the
# certificates of the router, the backend, the robots and the operators, the router's and the
# service's configs and their systemd units. Idempotent: what is already there is kept.
#
#   sudo deploy/server/setup.sh --host server.lan --robot scout [--robot rover] [--operator alice] ...
#
# --dry-run prints every action and changes nothing; --root DIR installs under DIR (tests);
# --no-install skips apt and pip; --no-systemctl skips useradd, chown and systemctl.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
dry_run=0
root=""
python="python3"
venv="/opt/rag3dsg/venv"
extras="backend,models"
host=""
robots=()
operators=()
backend="server"
do_install=1
do_systemctl=1
user="rag3dsg"
srv="/srv/rag3dsg"

usage() {
    sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
    cat <<EOF
options:
  --host NAME           the name or address robots and operators use to reach this server (in the router's certificate)
  --robot NAME          a robot to admit (repeatable): its certificate, and a place in the router's access control
  --operator NAME       an operator who may drive (repeatable)
  --backend NAME        the backend's certificate name (default: $backend)
  --extras LIST         the pip extras (default: $extras; 'gpu' adds SAM and CLIP)
  --dry-run             print every action, change nothing
  --root DIR            prefix of every installed path (default: /)
  --python PY           the Python that makes the venv (default: python3, 3.11 or newer)
  --venv DIR            the venv (default: $venv)
  --no-install          skip apt-get and pip (the certificates are then made with --python)
  --no-systemctl        skip useradd, chown and systemctl
EOF
}

# die, name_ok, run, put, put_once, make_dir
# shellcheck source=deploy/setup_lib.sh
source "$here/../setup_lib.sh"

while [ $# -gt 0 ]; do
    case "$1" in
        --host) [ $# -ge 2 ] || die "--host needs a name"; host="$2"; shift ;;
        --robot) [ $# -ge 2 ] || die "--robot needs a name"; robots+=("$2"); shift ;;
        --operator) [ $# -ge 2 ] || die "--operator needs a name"; operators+=("$2"); shift ;;
        --backend) [ $# -ge 2 ] || die "--backend needs a name"; backend="$2"; shift ;;
        --extras) [ $# -ge 2 ] || die "--extras needs a list"; extras="$2"; shift ;;
        --dry-run) dry_run=1 ;;
        --root) [ $# -ge 2 ] || die "--root needs a directory"; root="${2%/}"; shift ;;
        --python) [ $# -ge 2 ] || die "--python needs an interpreter"; python="$2"; shift ;;
        --venv) [ $# -ge 2 ] || die "--venv needs a directory"; venv="$2"; shift ;;
        --no-install) do_install=0 ;;
        --no-systemctl) do_systemctl=0 ;;
        -h|--help) usage; exit 0 ;;
        *) die "unknown option '$1' (see --help)" ;;
    esac
    shift
done

[ -n "$host" ] || die "--host is required: the name robots use to reach this server (e.g. server.lan)"
[[ "$host" =~ ^[A-Za-z0-9.:-]+$ ]] || die "--host '$host' is not a host name or address"
[ ${#robots[@]} -gt 0 ] || die "name at least one --robot"
for name in "${robots[@]}" "${operators[@]}" "$backend"; do
    name_ok "$name" || die "'$name' is not a valid name (lowercase letters, digits, '_', '-'; up to 63)"
done
[[ "$extras" =~ ^[a-z,]+$ ]] || die "--extras '$extras' is not a comma-separated list of extras"
[ -z "$root" ] || [ -d "$root" ] || [ "$dry_run" = 1 ] || die "--root '$root' is not a directory"

yaml_list() { local IFS=,; echo "[$*]"; }

# 1. Packages and the backend.
if [ "$do_install" = 1 ]; then
    run apt-get install -y --no-install-recommends python3-venv libusb-1.0-0 libgl1 libgomp1
    [ -x "$root$venv/bin/python" ] || run "$python" -m venv "$root$venv"
    run "$root$venv/bin/python" -m pip install --upgrade pip
    run "$root$venv/bin/python" -m pip install -c "$repo/constraints.txt" "${repo}[$extras]"
    certs_python="$root$venv/bin/python"
else
    echo "- skipped: apt-get install, the venv at $root$venv and pip install '.[$extras]' (--no-install)"
    certs_python="$python"
fi

# 2. The user the services run as and their folders.
if [ "$do_systemctl" = 1 ]; then
    if id -u "$user" >/dev/null 2>&1; then echo "= user $user (exists)"; else
        run useradd --system --create-home --home-dir "$srv" "$user"
    fi
else
    echo "- skipped: useradd $user (--no-systemctl)"
fi
for dir in /etc/rag3dsg "$srv" "$srv/certs" "$srv/keys" "$srv/runs" "$srv/models"; do make_dir "$dir"; done

# 3. The CA and every certificate (make_certs.py refuses to overwrite; an existing one is kept).
issue() {  # role name [extra make_certs args]
    local role="$1" name="$2"; shift 2
    if [ -e "$root$srv/certs/$role-$name/cert.pem" ]; then echo "= $root$srv/certs/$role-$name/ (exists, kept)"; else
        run "$certs_python" "$here/make_certs.py" issue "$role" "$name" --ca "$root$srv/certs/ca" \
            --out "$root$srv/certs/$role-$name" "$@"
    fi
}
if [ -e "$root$srv/certs/ca/ca.pem" ]; then echo "= $root$srv/certs/ca/ (exists, kept)"; else
    run "$certs_python" "$here/make_certs.py" ca --out "$root$srv/certs/ca"
fi
issue router main --host "$host"
issue backend "$backend"
for name in "${robots[@]}"; do issue robot "$name" --host "$host"; done
for name in "${operators[@]}"; do issue operator "$name" --host "$host"; done

# 4. The configs (kept once written: edit them there) and the units.
sed -e "s#^robots: .*#robots: $(yaml_list "${robots[@]}")#" \
    -e "s#^backends: .*#backends: [$backend]#" \
    -e "s#^operators: .*#operators: $(yaml_list "${operators[@]}")#" \
    -e "s#/opt/rag3dsg/src#$repo#" -e "s#/srv/rag3dsg#$srv#g" -e "s#backend-server#backend-$backend#" \
    "$here/router.yaml" | put_once /etc/rag3dsg/router.yaml 0644
sed -e "s#/srv/rag3dsg#$srv#g" -e "s#backend-server#backend-$backend#" "$here/serve.yaml" \
    | put_once /etc/rag3dsg/serve.yaml 0644
printf 'RAG3DSG_YOLOX_ONNX=%s/models/yolox_nano.onnx\n' "$srv" | put_once /etc/rag3dsg/serve.env 0600
sed "s#/opt/rag3dsg/venv#$venv#" "$here/rag3dsg-router.service" | put /etc/systemd/system/rag3dsg-router.service 0644
sed "s#/opt/rag3dsg/venv#$venv#" "$here/rag3dsg-serve.service" | put /etc/systemd/system/rag3dsg-serve.service 0644

# 5. Ownership and the units.
if [ "$do_systemctl" = 1 ]; then
    run chown -R "$user:$user" "$root$srv"
    run chmod 0750 "$root$srv/certs" "$root$srv/keys"
    run systemctl daemon-reload
    run systemctl enable rag3dsg-router rag3dsg-serve
else
    echo "- skipped: chown $user, systemctl daemon-reload/enable (--no-systemctl)"
fi
for name in "${robots[@]}"; do
    [ -e "$root$srv/keys/$name.key" ] || echo "! no stream key for $name yet: copy the robot's /etc/rag3dsg/stream.key to $srv/keys/$name.key (deploy/README.md)"
done
[ -e "$root$srv/models/yolox_nano.onnx" ] || echo "! no $srv/models/yolox_nano.onnx yet: copy the detector there (deploy/server/README.md)"
echo "done. Start with: sudo systemctl start rag3dsg-router rag3dsg-serve; follow: journalctl -u rag3dsg-serve -f"
