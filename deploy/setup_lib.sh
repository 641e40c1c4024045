# Helpers both setup scripts (jetson/setup.sh, server/setup.sh) source: every action is printed,
# done only without --dry-run ($dry_run), under the prefix $root, and only when something differs.
# shellcheck shell=bash

die() { echo "setup.sh: $*" >&2; exit 2; }

# A robot, operator or backend name: make_certs.py's rule (also a Zenoh key chunk).
name_ok() { [[ "$1" =~ ^[a-z0-9][a-z0-9_-]{0,62}$ ]]; }

# Run a command, or only print it under --dry-run.
run() {
    echo "+ $*"
    [ "$dry_run" = 1 ] || "$@"
}

# Install content (from stdin) at $root$1 with mode $2, only when it differs from what is there.
put() {
    local dest="$root$1" mode="$2" tmp
    tmp="$(mktemp)"
    cat >"$tmp"
    if [ -f "$dest" ] && cmp -s "$tmp" "$dest"; then
        echo "= $dest (unchanged)"
    else
        echo "+ install -D -m $mode $dest"
        [ "$dry_run" = 1 ] || install -D -m "$mode" "$tmp" "$dest"
    fi
    rm -f "$tmp"
}

# Install content (from stdin) only when missing (files the operator edits afterwards).
put_once() {
    local dest="$root$1" mode="$2"
    if [ -e "$dest" ]; then
        cat >/dev/null
        echo "= $dest (exists, kept)"
    else
        put "$1" "$mode"
    fi
}

make_dir() {
    if [ -d "$root$1" ]; then echo "= $root$1/ (exists)"; else run mkdir -p "$root$1"; fi
}
