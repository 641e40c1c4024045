"""`rag3dsg`: the backend's command line.

Each command takes a typed config: every field is a flag (`--help` shows its docstring), and
`--config FILE.yaml` loads a saved config first so flags override it. The resolved config is
saved beside every run's outputs.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable, Sequence

from shared.cli import dispatch
from shared.config import parse_cli


def _progress_bar(description: str):
    """A tqdm bar driven by (done, total) callbacks."""
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=description, unit="frame", dynamic_ncols=True, disable=None)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def sim_command(args: Sequence[str]) -> int:
    from shared.sim.pipeline import SimConfig, describe, run_sim

    config = parse_cli(SimConfig, list(args), prog="rag3dsg sim", description="Render a synthetic world's sensor streams and ground truth.")
    summary = run_sim(config, progress=_progress_bar("rendering"))
    print(describe(summary))
    return 0


def demo_command(args: Sequence[str]) -> int:
    from backend.demo import DemoConfig, run_demo

    config = parse_cli(DemoConfig, list(args), prog="rag3dsg demo", description="Run the pipeline on a synthetic world.")
    rows, _ = run_demo(config, progress=_stage_bars())
    width = max(len(stage) for stage, _ in rows)
    print(f"\nrag3dsg demo: outputs in {config.out}")
    for stage, result in rows:
        print(f"  {stage:<{width}}  {result}")
    return 0


def convert_command(args: Sequence[str]) -> int:
    import argparse

    from backend.ingest.converters import FORMATS, ConvertConfig, convert
    from backend.ingest.converters.gravity import UP_CHOICES

    parser = argparse.ArgumentParser(
        prog="rag3dsg convert",
        description="Convert a public RGB-D dataset into an edge-agent capture (rosbag2 directory of MCAP files).",
    )
    parser.add_argument("format", choices=sorted(FORMATS), help="dataset layout")
    parser.add_argument("src", type=Path, help="the dataset's folder")
    parser.add_argument("--out", type=Path, required=True, help="capture directory to create")
    parser.add_argument("--frame-stride", type=int, default=1, help="keep every n-th frame (default 1)")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all)")
    parser.add_argument("--no-register-depth", action="store_true",
                        help="7scenes: write the depth as the files hold it instead of reprojecting it into the colour camera")
    parser.add_argument("--skip-frames", type=int, default=0,
                        help="leave out this many frames at the start, e.g. to hold part of a sequence out (default 0)")
    parser.add_argument("--intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"), default=None,
                        help="override the dataset's intrinsics (TUM sequences without freiburg1/2/3 in their name)")
    parser.add_argument("--up", choices=UP_CHOICES, default="auto",
                        help="which way is up in the dataset's frame, written as the map's +z: auto (estimated from the "
                             "camera trajectory and the largest level plane, default), trajectory (the trajectory alone), keep (the "
                             "dataset's frame unchanged) or the axis pointing up (write a negative one as --up=-y)")
    options = parser.parse_args(list(args))
    config = ConvertConfig(frame_stride=options.frame_stride, max_frames=options.max_frames, skip_frames=options.skip_frames,
                           register_depth=not options.no_register_depth,
                           intrinsics=tuple(options.intrinsics) if options.intrinsics else None, up=options.up)
    summary = convert(options.format, options.src, options.out, config)
    print(f"wrote {summary.capture_dir}: {summary.frames_written} frames from {options.format} {summary.source}")
    for note in summary.notes:
        print(f"  note: {note}")
    return 0


def map_command(args: Sequence[str]) -> int:
    from backend.pipeline import MapConfig, build_map

    args = list(args)
    if args and not args[0].startswith("-"):  # `rag3dsg map CAPTURE ...`
        args = ["--capture", args[0], *args[1:]]
    config = parse_cli(MapConfig, args, prog="rag3dsg map", description="Fuse a capture's frames into 3D objects.")
    result = build_map(config, progress=_progress_bar("mapping"))
    stages = ", ".join(f"{name} {sec:.1f} s" for name, sec in result.seconds_per_stage.items())
    print(f"wrote {result.out}: {len(result.objects)} objects from {result.frames} frames ({stages})")
    if result.world is not None and result.seen_pixels:
        from backend.eval.mapping_metrics import evaluate_mapping

        print(f"against the synthetic ground truth: {evaluate_mapping(result.objects, result.world, result.seen_pixels).summary()}")
    return 0


def _stage_bars():
    """One tqdm bar per pipeline stage, driven by (stage, done, total) callbacks."""
    bars: dict[str, Callable[[int, int], None]] = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            bars[stage] = _progress_bar(stage)
        bars[stage](done, total)

    return update


def build_command(args: Sequence[str]) -> int:
    from backend.pipeline import BuildConfig, build_graph

    args = list(args)
    if args and not args[0].startswith("-"):  # `rag3dsg build CAPTURE ...`
        args = ["--capture", args[0], *args[1:]]
    config = parse_cli(BuildConfig, args, prog="rag3dsg build",
                       description="Build the scene graph of a capture: mapping, semantics, edges, graph.json.")
    result = build_graph(config, progress=_stage_bars())
    print(f"wrote {result.out}: graph.json ({len(result.graph.nodes)} nodes, {len(result.graph.edges)} edges), "
          f"metrics.json, graph.rrd")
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
    from backend.live import LiveConfig, live_main_args, run_live

    config = parse_cli(LiveConfig, live_main_args(list(args)), prog="rag3dsg live",
                       description="Follow a robot's Zenoh stream (gaps backfilled from its MCAP), map frames as they "
                                   "arrive and build the scene graph at the end of the capture. --robot NAME is short "
                                   "for --source.robot NAME.")
    try:
        result = run_live(config)
    except TimeoutError as error:
        print(f"rag3dsg live: {error}", file=sys.stderr)
        return 2
    stream = result.stream
    print(f"wrote {result.build.out}: graph.json ({len(result.build.graph.nodes)} nodes, {len(result.build.graph.edges)} "
          f"edges) from {result.build.map.frames} frames; received capture {result.capture} ({result.kept_messages} "
          f"messages: {stream.received_live} live, {stream.received_backfill} backfilled)")
    if not result.complete:
        problems = [f"{stream.lost_messages} messages lost"] if stream.lost else []
        if stream.ended_without_announcement or stream.end_message_count is None:
            problems.append("no end-of-capture announcement")
        elif stream.end_verified is False:
            problems.append("what arrived does not match the agent's end (count, topics or digest)")
        if stream.conflicts:
            problems.append(f"{stream.conflicts} messages arrived in two different versions (another peer publishes as the robot)")
        if stream.beyond_end:
            problems.append(f"{stream.beyond_end} messages came after the announced end")
        print(f"rag3dsg live: the stream was incomplete: {'; '.join(problems) or 'see stream.json'} (see stream.json; "
              "the robot's files are the record: `rag3dsg build` them)", file=sys.stderr)
        return 1
    return 0


def eval_command(args: Sequence[str]) -> int:
    """`rag3dsg eval RUN --gt FILE [--out FILE.json] [--score.FIELD VALUE ...]`: print and save the scores."""
    from backend.eval.scoring import EvalConfig, run_eval

    args = list(args)
    if args and not args[0].startswith("-"):  # `rag3dsg eval RUN ...`
        args = ["--run", args[0], *args[1:]]
    config = parse_cli(EvalConfig, args, prog="rag3dsg eval",
                       description="Score a build run's scene graph against ground truth (world.json or a YAML file).")
    score, out = run_eval(config)
    print(f"{config.run} against {config.gt}: {score.summary()}\n")
    print(score.markdown())
    for node in score.oversize:
        print(f"  oversize: node {node['id']} {node['caption']!r}, {node['longest_side_m']:.2f} m")
    for miss in score.missed_relations[:10]:
        print(f"  missed relation: {miss['text']}")
    if len(score.missed_relations) > 10:
        print(f"  ... and {len(score.missed_relations) - 10} more missed relations (see the JSON)")
    print(f"\nwrote {out}")
    return 0


COMMANDS: dict[str, tuple[Callable[[Sequence[str]], int], str]] = {
    "sim": (sim_command, "render a synthetic world's sensor streams and ground truth to a directory"),
    "convert": (convert_command, "convert 7-Scenes, TUM RGB-D, Replica or ScanNet data into a capture"),
    "map": (map_command, "fuse a capture's posed RGB-D frames into 3D objects, with a Rerun recording"),
    "build": (build_command, "build a capture's scene graph (mapping, semantics, edges) into graph.json and a Rerun recording"),
    "live": (live_command, "follow a robot's Zenoh stream, map it as it arrives and build its scene graph at the end"),
    "demo": (demo_command, "run the whole pipeline on a synthetic world and print a summary"),
    "eval": (eval_command, "score a build run's scene graph against ground truth (world.json or a hand-checked YAML file)"),
}


def main(argv: Sequence[str] | None = None) -> int:
    return dispatch("rag3dsg", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
