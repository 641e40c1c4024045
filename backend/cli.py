"""`rag3dsg`: the backend's command line.

Each command takes a typed config through shared/config.py `parse_cli`: every field is a flag
(`--help` shows its docstring), a field marked `tyro.conf.Positional` is a positional argument
(`rag3dsg build CAPTURE`), and `--config FILE.yaml` loads a saved config first so the arguments
override it. The resolved config is saved beside every run's outputs.

MapConfig and BuildConfig mark CAPTURE positional themselves (and choose their providers as
subcommands: `perception.segmenter:sam`). `eval` declares a subclass of EvalConfig here that
makes RUN positional and --gt required, and hands the stage an EvalConfig again (`_as`).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Annotated, Callable, Sequence, TypeVar

from tyro.conf import Positional, arg

from shared.cli import dispatch
from shared.config import parse_cli
from shared.progress import StageProgress

T = TypeVar("T")

def _as(cls: type[T], config: object) -> T:
    """`config` (an instance of a subclass of `cls`) as a plain `cls`, with the same field values."""
    return cls(**{f.name: getattr(config, f.name) for f in dataclasses.fields(cls) if f.init})


def sim_command(args: Sequence[str]) -> int:
    from shared.sim.pipeline import SimConfig, describe, run_sim

    config = parse_cli(SimConfig, list(args), prog="rag3dsg sim", description="Render a synthetic world's sensor streams and ground truth.")
    with StageProgress() as progress:  # bars on a terminal, lines on a pipe (shared/progress.py)
        progress.start("rendering")
        summary = run_sim(config, progress=progress.stage("rendering"))
    print(describe(summary))
    return 0


def demo_command(args: Sequence[str]) -> int:
    from backend.demo import DemoConfig, run_demo

    config = parse_cli(DemoConfig, list(args), prog="rag3dsg demo", description="Run the pipeline on a synthetic world.")
    with StageProgress() as progress:
        rows, _ = run_demo(config, progress=progress)
    width = max(len(stage) for stage, _ in rows)
    print(f"\nrag3dsg demo: outputs in {config.out}")
    for stage, result in rows:
        print(f"  {stage:<{width}}  {result}")
    return 0


def convert_command(args: Sequence[str]) -> int:
    from backend.ingest.converters import ConvertCommandConfig, convert

    config = parse_cli(ConvertCommandConfig, list(args), prog="rag3dsg convert",
                       description="Convert a public RGB-D dataset (7scenes, tum, replica, scannet) into an edge-agent "
                                   "capture (rosbag2 directory of MCAP files).")
    summary = convert(config.format, config.src, config.out, config, config.overwrite)
    print(f"wrote {summary.capture_dir}: {summary.frames_written} frames from {config.format} {summary.source}")
    for note in summary.notes:
        print(f"  note: {note}")
    return 0


def map_command(args: Sequence[str]) -> int:
    from backend.pipeline import MapConfig, build_map

    config = parse_cli(MapConfig, list(args), prog="rag3dsg map", description="Fuse a capture's frames into 3D objects.")
    with StageProgress() as progress:
        result = build_map(config, progress=progress)
    stages = ", ".join(f"{name} {sec:.1f} s" for name, sec in result.seconds_per_stage.items())
    print(f"wrote {result.out}: {len(result.objects)} objects from {result.frames} frames ({stages})")
    hint = result.empty_hint(config.ingest.frame_stride)
    if hint:
        print(f"rag3dsg map: {hint}", file=sys.stderr)
    if result.simulation is not None and result.simulation.seen_pixels:
        from backend.eval.mapping_metrics import evaluate_mapping

        print(f"against the synthetic ground truth: {evaluate_mapping(result.objects, result.simulation).summary()}")
    return 0


def build_command(args: Sequence[str]) -> int:
    from backend.pipeline import BuildConfig, build_graph

    config = parse_cli(BuildConfig, list(args), prog="rag3dsg build",
                       description="Build the scene graph of a capture: mapping, semantics, edges, graph.json.")
    with StageProgress() as progress:
        result = build_graph(config, progress=progress)
    print(f"wrote {result.out}: graph.json ({len(result.graph.nodes)} nodes, {len(result.graph.edges)} edges), "
          f"metrics.json, graph.rrd")
    hint = result.map.empty_hint(config.ingest.frame_stride)
    if hint:
        print(f"rag3dsg build: {hint}", file=sys.stderr)
    failures = result.metrics.get("provider_failures") or {}
    if failures:
        kinds = "; ".join(f"{role}: " + ", ".join(f"{n} {kind}" for kind, n in counts.items())
                          for role, counts in failures.items())
        print(f"rag3dsg build: {result.metrics['failed_share']:.0%} of the provider requests failed and fell back "
              f"(the objects they concern stay unnamed or unrelated): {kinds}; see metrics.json", file=sys.stderr)
    for key in ("mapping", "graph"):
        if key in result.metrics:
            print(f"  {key}: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                            for k, v in result.metrics[key].items() if not isinstance(v, list)))
    return 0


def live_command(args: Sequence[str]) -> int:
    from backend.live import LiveConfig, run_live

    config = parse_cli(LiveConfig, list(args), prog="rag3dsg live",
                       description="Follow a robot's Zenoh stream (gaps backfilled from its MCAP), map frames as they "
                                   "arrive and build the scene graph at the end of the capture. --robot NAME is short "
                                   "for --source.robot NAME.")
    import signal

    from backend.live import describe_incompleteness
    from shared.interrupts import interrupt_on

    # systemd and rag3dsg serve stop a run with SIGTERM: finish it as Ctrl-C does, never mid-write
    # of the received capture (shared/interrupts.py).
    previous = interrupt_on([signal.SIGTERM])
    try:
        result = run_live(config)
    except TimeoutError as error:
        print(f"rag3dsg live: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        import json

        try:  # a signal held over the run's last writes comes after them: the run may have ended otherwise
            state = json.loads((Path(config.out) / "status.json").read_text(encoding="utf-8"))["state"]
        except (OSError, ValueError, KeyError, TypeError):
            state = "interrupted"
        print(f"rag3dsg live: stopped; the capture received so far is kept in {config.capture} "
              f"({config.out}/status.json: {state})", file=sys.stderr)
        return 130
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    stream = result.stream
    print(f"wrote {result.build.out}: graph.json ({len(result.build.graph.nodes)} nodes, {len(result.build.graph.edges)} "
          f"edges) from {result.build.map.frames} frames; received capture {result.capture} ({result.kept_messages} "
          f"messages: {stream.received_live} live, {stream.received_backfill} backfilled)")
    hint = result.build.map.empty_hint(config.ingest.frame_stride)
    if hint:
        print(f"rag3dsg live: {hint}", file=sys.stderr)
    if not result.complete:
        print(f"rag3dsg live: the stream was incomplete: {describe_incompleteness(stream)} (see stream.json; "
              "the robot's files are the record: `rag3dsg build` them)", file=sys.stderr)
        return 1
    return 0


def serve_command(args: Sequence[str]) -> int:
    import signal
    import threading

    from backend.serve.config import ServeConfig
    from backend.serve.service import Serve

    config = parse_cli(ServeConfig, list(args), prog="rag3dsg serve",
                       description="Follow every robot that announces itself over Zenoh: one live run per robot session "
                                   "under RUNS/<robot>/<start>/, mapped as it arrives, its graph built when it ends.")
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    Serve(config, stop).run()
    print("rag3dsg serve: stopped")
    return 0


def router_command(args: Sequence[str]) -> int:
    from backend.router import RouterConfig, run_router

    args = list(args)
    # `--config FILE.json5` names the Zenoh file; parse_cli keeps --config for saved YAML configs.
    at = args.index("--config") if "--config" in args else -1
    if 0 <= at < len(args) - 1 and args[at + 1].endswith((".json5", ".json")):
        args[at] = "--zenoh-config"
    config = parse_cli(RouterConfig, args, prog="rag3dsg router",
                       description="Run a Zenoh router (mutual TLS, access control by certificate) from a Zenoh JSON5 file; "
                                   "--robots A B --backends server --operators alice generate the access control.")
    if config.print_config:
        from backend.router import router_zenoh_config

        print(str(router_zenoh_config(config, check_files=False)))  # the files may live elsewhere
        return 0
    run_router(config)
    print("rag3dsg router: stopped")
    return 0


def teleop_command(args: Sequence[str]) -> int:
    from backend.teleop.client import run_teleop
    from backend.teleop.config import TeleopClientConfig

    config = parse_cli(TeleopClientConfig, list(args), prog="rag3dsg teleop",
                       description="Drive a robot from this terminal (wasd or arrows, 1-5 and +/- speed, space stop, "
                                   "e emergency stop, c clear, q quit) or a gamepad (--input gamepad, hold the deadman), "
                                   "through the command gate of `edge-agent run --teleop.enabled`.")
    result = run_teleop(config)
    print(f"rag3dsg teleop: released {config.robot} ({result.twists_sent} Twists sent, {result.estops} e-stops)")
    return 0


def eval_command(args: Sequence[str]) -> int:
    """`rag3dsg eval RUN --gt FILE [--out FILE.json] [--score.FIELD VALUE ...]`: print and save the scores."""
    from backend.eval.scoring import EvalConfig, run_eval

    @dataclasses.dataclass(kw_only=True)
    class EvalCommand(EvalConfig):
        run: Positional[Annotated[Path, arg(metavar="RUN")]] = EvalConfig.run
        gt: Path = dataclasses.field()  # required (no default) here: run_eval has nothing to score without it

    config = _as(EvalConfig, parse_cli(EvalCommand, list(args), prog="rag3dsg eval",
                                       description="Score a build run's scene graph against ground truth (world.json "
                                                   "or a YAML file)."))
    score, out = run_eval(config)
    print(f"{config.run} against {config.gt}: {score.summary()}\n")
    print(score.markdown())
    for node in score.oversize:
        print(f"  oversize: node {node['id']} {node['caption']!r}, {node['longest_side_m']:.2f} m")
    wrong = [e for e in score.edge_scores if not e.correct and e.relation != "near"]
    for edge in wrong[:10]:
        print(f"  wrong edge: {edge.text}")
    if len(wrong) > 10:
        print(f"  ... and {len(wrong) - 10} more wrong on, in or part-of edges (see the JSON's edge_scores)")
    for miss in score.missed_relations[:10]:
        print(f"  missed relation: {miss['text']}")
    if len(score.missed_relations) > 10:
        print(f"  ... and {len(score.missed_relations) - 10} more missed relations (see the JSON)")
    print(f"\nwrote {out}")
    return 0


def query_command(args: Sequence[str]) -> int:
    from backend.graph.query import QueryConfig, describe, run_query

    config = parse_cli(QueryConfig, list(args), prog="rag3dsg query",
                       description="Rank a build run's nodes by a description in words (cosine similarity of "
                                   "caption embeddings).")
    result = run_query(config)
    if result.note:
        print(f"rag3dsg query: {result.note}", file=sys.stderr)
    print("\n".join(describe(config, result)))
    return 0


def export_command(args: Sequence[str]) -> int:
    from backend.export.graph_formats import ExportConfig, export_graph

    config = parse_cli(ExportConfig, list(args), prog="rag3dsg export",
                       description="Write a build run's scene graph as GraphML or networkx node-link JSON.")
    out, graph, edges = export_graph(config)
    print(f"wrote {out}: {len(graph.nodes)} nodes, {edges} edges ({config.format}; near in both directions)")
    return 0


def view_command(args: Sequence[str]) -> int:
    from backend.viz.capture_view import ViewConfig, view

    config = parse_cli(ViewConfig, list(args), prog="rag3dsg view",
                       description="Open a capture (its MCAP files, with the capture layout) or a run's recording "
                                   "(graph.rrd or map.rrd) in the Rerun viewer, or write it to --save FILE.rrd.")
    source = view(config)
    if config.save is not None:
        print(f"wrote {config.save}: the {source.kind} {config.path} as a Rerun recording (open it with `rerun {config.save}`)")
    return 0


COMMANDS: dict[str, tuple[Callable[[Sequence[str]], int], str]] = {
    "sim": (sim_command, "render a synthetic world's sensor streams and ground truth to a directory"),
    "convert": (convert_command, "convert 7-Scenes, TUM RGB-D, Replica or ScanNet data into a capture"),
    "map": (map_command, "fuse a capture's posed RGB-D frames into 3D objects, with a Rerun recording"),
    "build": (build_command, "build a capture's scene graph (mapping, semantics, edges) into graph.json and a Rerun recording"),
    "live": (live_command, "follow a robot's Zenoh stream, map it as it arrives and build its scene graph at the end"),
    "serve": (serve_command, "the backend as a service: follow every robot that announces itself, one live run per session"),
    "teleop": (teleop_command, "drive a robot from the keyboard or a gamepad through its command gate (one operator at a time)"),
    "router": (router_command, "run the server's Zenoh router with mutual TLS and access control (deploy/server/router.json5)"),
    "demo": (demo_command, "run the whole pipeline on a synthetic world and print a summary"),
    "eval": (eval_command, "score a build run's scene graph against ground truth (world.json or a hand-checked YAML file)"),
    "view": (view_command, "open a capture or a run's recording in the Rerun viewer (--save FILE.rrd writes it instead)"),
    "query": (query_command, "rank a build run's nodes by a description in words (\"something to sit on\")"),
    "export": (export_command, "write a build run's scene graph as GraphML or networkx node-link JSON"),
}


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch("rag3dsg", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
