#!/usr/bin/env python3
"""Set the robot's name and its stream through the server's router in an agent.yaml, in place.

    configure_agent.py /etc/rag3dsg/agent.yaml --robot scout --router server.lan:7447 [--certs /etc/rag3dsg/certs]

Sets `robot`, turns `stream.enabled` on, and points `stream.zenoh` and `teleop.zenoh` at the
router as a TLS client (CERTS/ca.pem, CERTS/cert.pem, CERTS/key.pem: the robot's files from the
server's make_certs.py). Every other line and every comment is kept. Only the standard library
(the Jetson's system Python runs it, before or without the venv).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

_KEY = re.compile(r"^(?P<indent> *)(?P<key>[a-z_0-9]+):(?P<rest>.*)$")
_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,62}$")  # make_certs.py's rule, also a Zenoh key chunk
_HOST_PORT = re.compile(r"^[A-Za-z0-9.-]+:[0-9]{1,5}$")


def configure(text: str, robot: str, router: str, certs: str) -> str:
    session = {"mode": '"client"', "connect": json.dumps([f"tls/{router}"]), "multicast_scouting": "false",
               "tls.root_ca": json.dumps(f"{certs}/ca.pem"), "tls.certificate": json.dumps(f"{certs}/cert.pem"),
               "tls.private_key": json.dumps(f"{certs}/key.pem")}
    values = {"robot": json.dumps(robot), "stream.enabled": "true",
              **{f"{side}.zenoh.{k}": v for side in ("stream", "teleop") for k, v in session.items()}}
    path: list[tuple[int, str]] = []
    done: set[str] = set()
    out = []
    for line in text.splitlines(keepends=True):
        match = _KEY.match(line)
        if match:
            indent = len(match["indent"])
            while path and path[-1][0] >= indent:
                path.pop()
            path.append((indent, match["key"]))
            dotted = ".".join(k for _, k in path)
            if dotted in values:
                line = f"{match['indent']}{match['key']}: {values[dotted]}\n"
                done.add(dotted)
        out.append(line)
    missing = sorted(set(values) - done)
    if missing:
        raise ValueError(f"not an agent.yaml with these settings: {', '.join(missing)} not found")
    return "".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="configure_agent.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", type=Path)
    parser.add_argument("--robot", required=True, help="the robot's name (its certificate's name)")
    parser.add_argument("--router", required=True, help="HOST:PORT of the server's router, e.g. server.lan:7447")
    parser.add_argument("--certs", default="/etc/rag3dsg/certs", help="directory of ca.pem, cert.pem, key.pem")
    args = parser.parse_args(argv)
    if not _NAME.match(args.robot):
        parser.error(f"robot name {args.robot!r}: lowercase letters, digits, '_', '-' (as its certificate)")
    if not _HOST_PORT.match(args.router):
        parser.error(f"--router {args.router!r} is not HOST:PORT")
    try:
        before = args.file.read_text(encoding="utf-8")
        text = configure(before, args.robot, args.router, args.certs.rstrip("/"))
    except (OSError, ValueError) as error:
        print(f"configure_agent.py: {error}", file=sys.stderr)
        return 2
    if text == before:
        print(f"= {args.file} (robot {args.robot} through tls/{args.router}: unchanged)")
        return 0
    tmp = args.file.with_name(f".{args.file.name}.part")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(args.file)  # whole or not at all
    print(f"{args.file}: robot {args.robot}, streaming through tls/{args.router} with {args.certs}/cert.pem")
    return 0


if __name__ == "__main__":
    sys.exit(main())
