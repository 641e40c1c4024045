"""Screenshots of a build's Rerun recording, made the way a user sees it (the README's pictures).

    .venv/bin/python scripts/review_screenshots.py runs/demo/build --out docs/images

Opens RUN/graph.rrd in the Rerun viewer on a virtual display (benchmarks/headless_viewer.py)
twice and writes two PNGs into --out:

- `graph.png`: the finished scene graph alone, on the `frame` timeline, looking at the
  objects: every node's caption and every relation readable in the 3D view;
- `review.png`: the recording's own layout on the `object` timeline, the time cursor moved
  (with a click on the scrubber, as a user would) to an object that RAG re-captioned: it is highlighted
  in the map beside its crop, re-shot and caption card.

With `--capture CAPTURE`, also `capture.png`: the capture as `rag3dsg view` lays it out (TF
tree, camera, depth cloud, colour and depth images, IMU). Prints the viewer's load time for each. Needs `xvfb x11-apps imagemagick mesa-vulkan-drivers
xdotool`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.headless_viewer import HeadlessViewer  # noqa: E402


def graph_blueprint(nodes: list[dict]):
    """The 3D view alone, looking down at the object nodes from their south-west."""
    import numpy as np
    import rerun.blueprint as rrb

    objects = [n for n in nodes if not n["is_background"]] or nodes
    centers, halves = np.array([n["center"] for n in objects]), np.array([n["extent"] for n in objects]) / 2
    low, high = (centers - halves).min(axis=0), (centers + halves).max(axis=0)
    target = (low + high) / 2
    span = float(max(np.linalg.norm(high - low), 1.0))
    direction = np.array([-0.4, -0.8, 0.65])
    eye = target + direction / np.linalg.norm(direction) * 0.9 * span
    return rrb.Blueprint(
        rrb.Spatial3DView(origin="world", name="scene graph",
                          contents=["+ world/**", "- world/camera/**", "- world/review/**"],
                          overrides={"world/graph/near": rrb.EntityBehavior(visible=False)},
                          eye_controls=rrb.EyeControls3D(position=eye.tolist(), look_target=target.tolist(),
                                                         eye_up=[0.0, 0.0, 1.0])),
        rrb.TimePanel(timeline="frame", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def review_step(nodes: list[dict]) -> int:
    """Index on the `object` timeline (the nodes' order) of the node to show: the first one RAG
    changed, else the first one RAG asked, else the last."""
    for wanted in (lambda n: n["caption_rule"] == "rag" and n["caption"] != n["consensus_caption"],
                   lambda n: n["rag_anchor"] is not None):
        for i, node in enumerate(nodes):
            if wanted(node):
                return i
    return len(nodes) - 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a build's run directory (graph.json, graph.rrd)")
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    parser.add_argument("--capture", type=Path, default=None,
                        help="also shoot this capture as `rag3dsg view` lays it out (capture.png)")
    parser.add_argument("--display", default=":99")
    args = parser.parse_args(argv)
    recording, graph_file = args.run / "graph.rrd", args.run / "graph.json"
    for path in (recording, graph_file):
        if not path.is_file():
            parser.error(f"{path} does not exist: pass a `rag3dsg build` run directory")
    nodes = json.loads(graph_file.read_text(encoding="utf-8"))["nodes"]
    step = review_step(nodes)
    with HeadlessViewer(args.display) as viewer, tempfile.TemporaryDirectory() as tmp:
        layout = Path(tmp) / "graph.rbl"
        graph_blueprint(nodes).save("rag3dsg", layout)
        seconds = viewer.open(recording, layout)
        print(f"graph view: loaded in {seconds:.1f} s -> {viewer.screenshot(args.out / 'graph.png')}")
        seconds = viewer.open(recording)
        viewer.scrub_to(step, len(nodes))  # the viewer opens at the last object
        viewer.wait_idle()
        node = nodes[step]
        print(f"review of object {node['id']} ({node['consensus_caption']} -> {node['caption']}): loaded in "
              f"{seconds:.1f} s -> {viewer.screenshot(args.out / 'review.png')}")
        if args.capture is not None:
            from backend.viz.capture_view import ViewConfig, view

            saved = Path(tmp) / "capture.rrd"
            view(ViewConfig(path=args.capture, save=saved))
            seconds = viewer.open(saved)
            print(f"capture {args.capture}: loaded in {seconds:.1f} s -> {viewer.screenshot(args.out / 'capture.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
