"""The router's access control for named robots, backends and operators (Zenoh 1.10 ACL rules).

Zenoh's access control has no per-subject placeholder in key expressions, so every robot needs
rules of its own: it may put, declare queryables and hold its token only under its own name
(`rag3dsg/<robot>/**` and its verbatim '@' control keys, which `**` never matches), never on its
own `cmd_vel` (deny beats allow), answer only queries on its own keys and hear only its own
commands. Backends follow every robot; operators put `cmd_vel` and query the command gate.

`access_control(robots, backends, operators)` builds the whole `access_control` section;
deploy/server/router.json5 holds it for one robot (`scout`), backend `server` and operator
`alice`, and `rag3dsg router --robots A B ...` replaces the file's section with this one.
A subject is matched by the certificate's common name, `<role>:<name>` (make_certs.py).
"""

from __future__ import annotations

from collections.abc import Sequence

from shared.errors import ConfigError
from shared.topics import validate_robot_name

_CONTROL = ("@end", "@alive", "@backfill", "@teleop")


def _robot_rules(robot: str) -> list[dict]:
    own = f"rag3dsg/{robot}"
    return [
        {"id": f"{robot}_publish", "permission": "allow", "flows": ["ingress"],
         "messages": ["put", "delete", "declare_queryable", "liveliness_token"],
         "key_exprs": [f"{own}/**", *(f"{own}/{c}" for c in _CONTROL)]},
        {"id": f"{robot}_not_cmd_vel", "permission": "deny", "flows": ["ingress"],
         "messages": ["put", "delete"], "key_exprs": [f"{own}/cmd_vel"]},
        {"id": f"{robot}_serve", "permission": "allow", "flows": ["egress"],
         "messages": ["query", "put"],
         "key_exprs": [f"{own}/@backfill", f"{own}/@end", f"{own}/@teleop", f"{own}/cmd_vel"]},
        # Its publishers send only where subscribers are declared: it must hear of the backend's
        # (declared per robot, rag3dsg/<robot>/**, as ZenohLiveSource does: a rag3dsg/** one is not passed on).
        {"id": f"{robot}_subscribers", "permission": "allow", "flows": ["egress"],
         "messages": ["declare_subscriber"], "key_exprs": [f"{own}/**", f"{own}/@end"]},
        {"id": f"{robot}_replies", "permission": "allow", "flows": ["ingress"],
         "messages": ["reply", "declare_subscriber"],
         "key_exprs": [f"{own}/**", f"{own}/@end", f"{own}/@teleop"]},
    ]


_BACKEND_RULES = [
    {"id": "backend_follow", "permission": "allow", "flows": ["ingress"],
     "messages": ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
     "key_exprs": ["rag3dsg/**", "rag3dsg/*/@end", "rag3dsg/*/@alive", "rag3dsg/*/@backfill"]},
    {"id": "backend_receive", "permission": "allow", "flows": ["egress"],
     "messages": ["put", "delete", "reply", "liveliness_token"],
     "key_exprs": ["rag3dsg/**", "rag3dsg/*/@end", "rag3dsg/*/@alive"]},
]

_OPERATOR_RULES = [
    {"id": "operator_drive", "permission": "allow", "flows": ["ingress"],
     "messages": ["put", "query", "declare_subscriber"], "key_exprs": ["rag3dsg/*/cmd_vel", "rag3dsg/*/@teleop"]},
    {"id": "operator_receive", "permission": "allow", "flows": ["egress"],
     "messages": ["reply"], "key_exprs": ["rag3dsg/*/@teleop"]},
]


def _names(kind: str, names: Sequence[str]) -> list[str]:
    out: list[str] = []
    for name in names:
        validate_robot_name(name)  # one key chunk: the same rule makes a sane common-name part
        if ":" in name:
            raise ConfigError(f"{kind} name {name!r} may not contain ':' (the common name is '{kind}:<name>')")
        if name in out:
            raise ConfigError(f"{kind} {name!r} is named twice")
        out.append(name)
    return out


def access_control(robots: Sequence[str], backends: Sequence[str], operators: Sequence[str]) -> dict:
    """The `access_control` section admitting exactly these robots, backends and operators."""
    robots, backends, operators = (_names("robot", robots), _names("backend", backends),
                                   _names("operator", operators))
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    for robot in robots:
        robot_rules = _robot_rules(robot)
        rules += robot_rules
        subjects.append({"id": f"robot_{robot}", "cert_common_names": [f"robot:{robot}"]})
        policies.append({"rules": [r["id"] for r in robot_rules], "subjects": [f"robot_{robot}"]})
    for kind, names, kind_rules in (("backends", backends, _BACKEND_RULES), ("operators", operators, _OPERATOR_RULES)):
        if names:
            rules += kind_rules
            role = kind[:-1]
            subjects.append({"id": kind, "cert_common_names": [f"{role}:{n}" for n in names]})
            policies.append({"rules": [r["id"] for r in kind_rules], "subjects": [kind]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
