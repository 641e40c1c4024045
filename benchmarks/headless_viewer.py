"""The Rerun viewer on a virtual display, as a user would see it: for screenshots and load times.

Rerun draws with wgpu; under Xvfb it needs the Composite extension (plain Xvfb draws black)
and Mesa's Vulkan driver (software rendering: slow, but what a GPU-less server has). The
machine needs `xvfb x11-apps imagemagick mesa-vulkan-drivers` (and `xdotool` to move the time
cursor); `HeadlessViewer` says which one is missing.

"Loaded" is measured as the moment the viewer goes idle: Rerun repaints only when something
changes, so while a file streams in it is busy, and once everything is in and drawn its CPU
use falls to near zero.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import psutil

SCREEN = "1600x1000x24"
RERUN = Path(sys.executable).with_name("rerun")


def _require(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        raise SystemExit(f"missing {', '.join(missing)}: apt-get install -y xvfb x11-apps imagemagick "
                         "mesa-vulkan-drivers xdotool")


class HeadlessViewer:
    """Xvfb on `display` (started if not already running) and one Rerun viewer on it."""

    def __init__(self, display: str = ":99", port: int = 9890) -> None:
        _require("Xvfb", "xwd", "convert")
        self.display, self.port = display, port
        self.env = {**os.environ, "DISPLAY": display, "WGPU_BACKEND": "vulkan"}
        self._xvfb = None
        self._viewer: subprocess.Popen | None = None
        if not Path(f"/tmp/.X{display.lstrip(':')}-lock").exists():
            self._xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", SCREEN, "-extension", "Composite"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            time.sleep(2.0)

    def open(self, *files: Path) -> float:
        """Start the viewer on `files` (.rrd, .rbl); return the seconds until it went idle."""
        self.close_viewer()
        started = time.monotonic()
        self._viewer = subprocess.Popen([str(RERUN), "--port", str(self.port), *map(str, files)], env=self.env,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return self.wait_idle(started)

    def wait_idle(self, started: float | None = None, idle_cpu_percent: float = 10.0, idle_for_s: float = 2.0,
                  timeout_s: float = 600.0) -> float:
        """Seconds from `started` (a time.monotonic(); default now) until the viewer's CPU use
        stayed below `idle_cpu_percent` for `idle_for_s`."""
        started = time.monotonic() if started is None else started
        process = psutil.Process(self._viewer.pid)
        quiet_since = None
        time.sleep(1.0)  # the window has to exist before idleness means anything
        while time.monotonic() - started < timeout_s:
            procs = [process, *process.children(recursive=True)]
            for p in procs:
                p.cpu_percent(None)
            time.sleep(0.5)
            busy = sum(p.cpu_percent(None) for p in procs if p.is_running())
            now = time.monotonic()
            if busy < idle_cpu_percent:
                quiet_since = quiet_since or now - 0.5
                if now - quiet_since >= idle_for_s:
                    return quiet_since - started
            else:
                quiet_since = None
            if self._viewer.poll() is not None:
                raise RuntimeError(f"the Rerun viewer exited with {self._viewer.returncode}")
        raise TimeoutError(f"the viewer was still busy after {timeout_s:.0f} s")

    def click(self, x: int, y: int) -> None:
        """A left click at screen pixel (x, y)."""
        _require("xdotool")
        subprocess.run(["xdotool", "mousemove", str(x), str(y), "click", "1"], env=self.env, check=True)
        time.sleep(1.0)

    def scrub_to(self, step: int, steps: int) -> None:
        """Put the time cursor on `step` of a sequence timeline of `steps` (0..steps-1) by clicking
        the collapsed time panel's scrubber, which spans x 349..1489 on the 1600-pixel screen."""
        self.click(round(349 + 1140 * step / max(steps - 1, 1)), 984)

    def screenshot(self, path: Path) -> Path:
        """The whole virtual screen as a PNG (the pointer parked in a corner first: no hover tooltips)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        if shutil.which("xdotool"):
            subprocess.run(["xdotool", "mousemove", "1599", "999"], env=self.env, check=False)
            time.sleep(1.0)
        xwd = subprocess.run(["xwd", "-root", "-silent"], env=self.env, check=True, capture_output=True).stdout
        subprocess.run(["convert", "xwd:-", str(path)], input=xwd, check=True)
        return path

    def close_viewer(self) -> None:
        """Stop the viewer: the `rerun` script and the binary it starts."""
        if self._viewer is not None and self._viewer.poll() is None:
            procs = [psutil.Process(self._viewer.pid)]
            procs += procs[0].children(recursive=True)
            for p in procs:
                p.terminate()
            _, alive = psutil.wait_procs(procs, timeout=10)
            for p in alive:
                p.kill()
        self._viewer = None

    def close(self) -> None:
        self.close_viewer()
        if self._xvfb is not None:
            self._xvfb.terminate()
            self._xvfb.wait(10)

    def __enter__(self) -> HeadlessViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
