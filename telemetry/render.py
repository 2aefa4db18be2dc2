"""Looking at a recording with the real Rerun viewer, without a display: screenshots of every view.

:class:`Viewer` starts the viewer that comes with rerun-sdk in headless mode
(``rerun --headless``: the same viewer, drawn offscreen; with Mesa's software
Vulkan driver, Debian's ``mesa-vulkan-drivers``, where there is no GPU) and
drives it through the SDK's viewer control API (``rerun.experimental.ViewerClient``):
open a recording, put the time cursor at its end, choose each tab of the
layout in turn, and take a screenshot of the whole window or of one view.

:func:`view_report` is what a person would check by eye: for every view of
the recording's layout, its picture with the recording's data and its
picture with no data at all (the same layout with every view's contents
emptied), and how many pixels differ. A view that shows nothing looks like
its empty panel.

``python -m dyrac.telemetry.render FILE.rrd OUT.png [--tab NAME] [--size 1600x1000]``
writes one screenshot (``scripts/screenshots`` makes the documentation's).
"""

from __future__ import annotations

import argparse
import copy
import io
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

#: a query that matches nothing: a view with it is the empty panel of its kind
NOTHING = "+ /__no_data__"


class RenderError(RuntimeError):
    """The viewer could not start or answer (one-line message)."""


def viewer_executable() -> str:
    """The native viewer binary installed with rerun-sdk (not its Python wrapper)."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    raise RenderError("the rerun viewer is not installed (it comes with rerun-sdk)")


def software_vulkan() -> bool:
    """Whether a Vulkan driver is installed for the viewer (Mesa's lavapipe counts)."""
    dirs = [Path(d) for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")]
    return any(d.is_dir() and any(d.glob("*.json")) for d in dirs)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass(frozen=True)
class ViewShot:
    """One view's pictures: with the recording's data, and its empty panel."""

    name: str
    view_class: str
    data: bytes  #: PNG
    empty: bytes  #: PNG
    differing: float  #: fraction of pixels that differ between the two
    reports: tuple[str, ...]  #: what the viewer said failed to show

    def save(self, folder: Path) -> tuple[Path, Path]:
        stem = "".join(c if c.isalnum() else "_" for c in self.name).strip("_")
        a, b = folder / f"{stem}.png", folder / f"{stem}.empty.png"
        a.write_bytes(self.data)
        b.write_bytes(self.empty)
        return a, b


class Viewer:
    """A headless Rerun viewer of ``size`` (width, height) logical points, closed by :meth:`close`."""

    def __init__(self, size: tuple[int, int] = (1600, 1000), start_timeout: float = 60.0) -> None:
        from rerun.experimental import ViewerClient

        self.port = _free_port()
        self.proc = subprocess.Popen(
            [viewer_executable(), "--headless", "--port", str(self.port), "--window-size",
             f"{size[0]}x{size[1]}", "--hide-welcome-screen", "--memory-limit", "1GB"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        deadline = time.monotonic() + start_timeout
        while True:
            if self.proc.poll() is not None:
                err = self.proc.stderr.read().decode(errors="replace").strip().splitlines() if self.proc.stderr else []
                raise RenderError(f"the rerun viewer ended at start ({self.proc.returncode}): "
                                  f"{err[-1] if err else 'no message'}")
            try:
                socket.create_connection(("127.0.0.1", self.port), 0.2).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    self.close()
                    raise RenderError(f"the rerun viewer did not listen on port {self.port} "
                                      f"within {start_timeout:g} s") from None
                time.sleep(0.1)
        self.client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
        self.store: str | None = None
        self._started = time.monotonic()

    def __enter__(self) -> "Viewer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """End the viewer (its whole process group: the viewer and what it started)."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait(10)
        if self.proc.stderr is not None:
            self.proc.stderr.close()

    # -- a recording --------------------------------------------------------------------------
    def open(self, rrd: str | Path, timeout: float = 60.0) -> str:
        """Open ``rrd``, wait until it is loaded, pause with the time cursor at its end."""
        result = self.client.open(str(Path(rrd).resolve()))
        deadline = time.monotonic() + timeout
        while True:
            state = self.client.get_state()
            if not state.loading and state.active_recording:
                break
            if time.monotonic() > deadline:
                raise RenderError(f"{rrd}: not loaded within {timeout:g} s")
            time.sleep(0.1)
        store = state.active_recording or (result.store_ids[0] if result.store_ids else None)
        if store is None:
            raise RenderError(f"{rrd}: the viewer holds no recording of it")
        self.store = store
        rec = next(r for r in state.recordings if r.store_id == store)
        # the layout's own timeline (the time panel's), else bench time, else any with data
        chosen = self.blueprint().get("/time_panel", {}).get("TimePanelBlueprint", {}).get("timeline")
        timeline = next((t for t in rec.timelines if t.name == chosen and t.end is not None), None) or \
            next((t for t in rec.timelines if t.name == "bench_time" and t.end is not None), None) or \
            next(t for t in rec.timelines if t.end is not None)
        import numpy as np

        last = int(timeline.end or 0)  # a timeline with data (chosen above)
        kind = _time_kind(timeline.time_type)
        if kind == "sequence":
            self.client.set_time(timeline.name, sequence=last, play_state="paused")
        elif kind == "duration":
            self.client.set_time(timeline.name, duration=np.timedelta64(last, "ns"), play_state="paused")
        else:
            self.client.set_time(timeline.name, timestamp=np.datetime64(last, "ns"), play_state="paused")
        return store

    def blueprint(self) -> dict[str, Any]:
        return self.client.get_blueprint(store_id=self.store).blueprint

    def set_blueprint(self, bp: dict[str, Any]) -> None:
        self.client.set_blueprint(bp, store_id=self.store)
        self._settle()

    def _settle(self, frames: int = 3) -> None:
        # the layout takes effect on the next frames: a whole-window screenshot paints them
        for _ in range(frames):
            self.client.take_screenshot(max_size=64)

    #: s the viewer's start-up notice stays on screen (it would cover a corner of the pictures)
    NOTICE = 6.0

    def screenshot(self, view_id: str | None = None) -> bytes:
        wait = self._started + self.NOTICE - time.monotonic()
        if wait > 0:
            time.sleep(wait)
            self._settle()
        return self.client.take_screenshot(view_id)

    def reports(self) -> dict[str, tuple[str, ...]]:
        """Per view id, what the viewer says failed to show in it."""
        return {v.view_id: tuple(f"{r.severity}: {r.summary}" for r in v.reports)
                for v in self.client.get_state().views}


def _time_kind(time_type: str) -> str:
    return {"sequence": "sequence", "duration": "duration", "timestamp": "timestamp"}.get(time_type, "duration")


# -- the layout, as the viewer holds it ----------------------------------------------------------
def _kids(bp: dict[str, Any], ref: str) -> list[str]:
    entry = bp.get(f"/{ref}", {}).get("ContainerBlueprint", {})
    return list(entry.get("contents", []))


def _root(bp: dict[str, Any]) -> str:
    return "container/" + bp["/viewport"]["ViewportBlueprint"]["root_container"]


def visible_views(bp: dict[str, Any]) -> list[str]:
    """The view ids shown with the layout's active tabs, in layout order."""
    out: list[str] = []

    def walk(ref: str) -> None:
        if ref.startswith("view/"):
            out.append(ref.split("/", 1)[1])
            return
        entry = bp.get(f"/{ref}", {}).get("ContainerBlueprint", {})
        kids = list(entry.get("contents", []))
        if entry.get("container_kind") == "Tabs" and kids:
            walk(entry.get("active_tab") or kids[0])
        else:
            for k in kids:
                walk(k)

    walk(_root(bp))
    return out


def tab_choices(bp: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """The layout with each tab of each tab container active in turn (the first: as it is)."""
    yield bp
    for key, value in bp.items():
        entry = value.get("ContainerBlueprint") if isinstance(value, dict) else None
        if not entry or entry.get("container_kind") != "Tabs":
            continue
        for tab in entry.get("contents", []):
            if tab == entry.get("active_tab"):
                continue
            other = copy.deepcopy(bp)
            other[key]["ContainerBlueprint"]["active_tab"] = tab
            yield other


def emptied(bp: dict[str, Any]) -> dict[str, Any]:
    """The layout with every view's contents replaced by a query that matches nothing."""
    out = copy.deepcopy(bp)
    for key, value in out.items():
        if key.endswith("/ViewContents") and "ViewContents" in value:
            value["ViewContents"]["query"] = [NOTHING]
    return out


def tab_named(bp: dict[str, Any], name: str) -> dict[str, Any]:
    """The layout with the tab (a container or view) named ``name`` active in its tab container."""
    out = copy.deepcopy(bp)
    names = {k.lstrip("/"): (v.get("ContainerBlueprint") or v.get("ViewBlueprint") or {}).get("display_name")
             for k, v in bp.items() if isinstance(v, dict)}
    for value in out.values():
        entry = value.get("ContainerBlueprint") if isinstance(value, dict) else None
        if entry and entry.get("container_kind") == "Tabs":
            for tab in entry.get("contents", []):
                if names.get(tab) == name:
                    entry["active_tab"] = tab
                    return out
    raise RenderError(f"no tab named {name!r} in the layout (tabs: "
                      f"{', '.join(n for n in names.values() if n)})")


def view_names(bp: dict[str, Any]) -> dict[str, tuple[str, str]]:
    """Per view id: its name and class, as the layout has them."""
    out = {}
    for key, value in bp.items():
        if key.startswith("/view/") and key.count("/") == 2 and "ViewBlueprint" in value:
            v = value["ViewBlueprint"]
            out[key.split("/")[2]] = (v.get("display_name") or "", v.get("class_identifier") or "")
    return out


# -- comparing pictures ---------------------------------------------------------------------------
def differing(a: bytes, b: bytes, threshold: int = 32) -> float:
    """The fraction of pixels whose colour differs by more than ``threshold`` in a channel."""
    import numpy as np
    from PIL import Image

    x = np.asarray(Image.open(io.BytesIO(a)).convert("RGB"), dtype=np.int16)
    y = np.asarray(Image.open(io.BytesIO(b)).convert("RGB"), dtype=np.int16)
    h, w = min(x.shape[0], y.shape[0]), min(x.shape[1], y.shape[1])  # a view may round a pixel apart
    return float((np.abs(x[:h, :w] - y[:h, :w]).max(axis=2) > threshold).mean())


def view_report(rrd: str | Path, size: tuple[int, int] = (1600, 1000),
                only: set[str] | None = None) -> list[ViewShot]:
    """Every view of ``rrd``'s layout with its data and as its empty panel (see the module docstring).

    :param only: the names of the views to look at (None: all).
    """
    with Viewer(size) as viewer:
        viewer.open(rrd)
        bp = viewer.blueprint()
        names = view_names(bp)
        data: dict[str, bytes] = {}
        empty: dict[str, bytes] = {}
        reports: dict[str, tuple[str, ...]] = {}
        for choice in tab_choices(bp):
            shown = [v for v in visible_views(choice) if v not in data
                     and (only is None or names.get(v, ("", ""))[0] in only)]
            if not shown:
                continue
            viewer.set_blueprint(choice)
            for v in shown:
                data[v] = viewer.screenshot(v)
            reports.update(viewer.reports())
            viewer.set_blueprint(emptied(choice))
            for v in shown:
                empty[v] = viewer.screenshot(v)
        viewer.set_blueprint(bp)
    return [ViewShot(names.get(v, (v, ""))[0], names.get(v, ("", ""))[1], data[v], empty[v],
                     differing(data[v], empty[v]), reports.get(v, ())) for v in data]


def screenshot(rrd: str | Path, out: str | Path, tab: str | None = None,
               size: tuple[int, int] = (1600, 1000)) -> Path:
    """The whole window showing ``rrd`` (with the tab named ``tab`` active), into the PNG ``out``."""
    with Viewer(size) as viewer:
        viewer.open(rrd)
        bp = viewer.blueprint()
        viewer.set_blueprint(tab_named(bp, tab) if tab else bp)
        png = viewer.screenshot()
    p = Path(out)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    tmp.write_bytes(png)
    os.replace(tmp, p)
    return p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m dyrac.telemetry.render",
                                 description="A screenshot of a recording in the real Rerun viewer, headless.")
    ap.add_argument("rrd")
    ap.add_argument("out", help="the PNG to write")
    ap.add_argument("--tab", help="the tab (of the layout's tab containers) to show")
    ap.add_argument("--size", default="1600x1000", help="window size in points (default 1600x1000)")
    args = ap.parse_args(argv)
    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
        screenshot(args.rrd, args.out, args.tab, (w, h))
    except (RenderError, ValueError, OSError) as exc:
        print(f"render: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
