"""``rgx view``, ``rgx render`` and ``rgx export-ros``: watching a team live, and a
recording as a video or a ROS 2 bag.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path
from typing import Annotated

import typer

from rgx.cli.common import (
    ConnectOpt,
    LiveHostOpt,
    LivePortOpt,
    LogOpt,
    RecordOpt,
    ZenohFileOpt,
    app,
    check_record_path,
    fail,
    load_truth,
    zenoh_config,
)
from rgx.maps import MAX_ROBOTS


@app.command("view")
def view_cmd(
    connect: ConnectOpt = None,
    config_file: ZenohFileOpt = None,
    host: LiveHostOpt = "127.0.0.1",
    port: LivePortOpt = 8765,
    record: RecordOpt = None,
    map_name: Annotated[
        str | None,
        typer.Option(
            "--map",
            help="The team's map (name or YAML), to show the explored share of its "
            "observable area; the robots' starts are taken from it.",
        ),
    ] = None,
    robots: Annotated[
        int, typer.Option("--robots", "-n", min=1, max=MAX_ROBOTS, help="Team size, with --map.")
    ] = 4,
    sensor_range_m: Annotated[float, typer.Option(help="Sensor range, with --map.")] = 6.0,
    log_level: LogOpt = "INFO",
) -> None:
    """Watch a running team in Foxglove: serve its channels over WebSocket (and record)."""
    from rgx.node.process import setup_logging

    setup_logging("view", log_level)

    from rgx.recording.live import RecordSession, run_view
    from rgx.transport.bus import ZenohBus, ZenohOpenError

    check_record_path(record)
    default = ["tcp/127.0.0.1:7447"] if config_file is None else []
    cfg = zenoh_config(connect or default, None, config_file)
    observable = None
    if map_name is not None:
        from rgx.algo.bounds import observable_mask

        truth, starts = load_truth(map_name, robots=robots)
        observable = observable_mask(truth, starts[:, :2], sensor_range_m, 0.3)

    async def main() -> dict[str, object]:
        bus = await ZenohBus.open(cfg)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        session = RecordSession(record=record, live=(host, port), observable=observable)
        try:
            assert session.live is not None
            typer.echo(session.live.banner(), err=True)
            await run_view(bus, session.recorder, stop)
        finally:
            summary = session.close()
            await bus.aclose()
        return summary

    try:
        summary = asyncio.run(main())
    except ZenohOpenError as exc:
        fail(" ".join(str(exc).split()))
    except OSError as exc:
        fail(str(exc))
    if record is not None:
        typer.echo(f"recorded {sum(summary.get('messages', {}).values())} messages in {record}")  # type: ignore[attr-defined]


@app.command("render")
def render_cmd(
    recording: Annotated[
        Path,
        typer.Argument(help="An MCAP recording, or a folder holding one (e.g. a results folder)."),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="The animation: .gif, or .mp4 (needs rgx[video]).")
    ],
    fps: Annotated[float, typer.Option(min=1.0, max=60.0, help="Frames per second.")] = 10.0,
    speedup: Annotated[
        float, typer.Option(min=0.1, help="Simulated seconds per second of animation.")
    ] = 20.0,
    scale: Annotated[
        int | None, typer.Option(min=1, max=16, help="Pixels per cell (default: ~600 px wide).")
    ] = None,
    max_frames: Annotated[int, typer.Option(min=1, help="At most this many frames.")] = 3000,
) -> None:
    """Animate a recorded run: map, regions, robots, trajectories, time and explored share."""
    from rgx.recording.reader import find_recording
    from rgx.recording.video import render_recording

    if out.suffix.lower() not in (".gif", ".mp4"):
        fail(f"--out must end in .gif or .mp4, got {out}")
    if not out.parent.is_dir():
        fail(f"folder {out.parent} of --out does not exist")
    try:
        path = find_recording(recording)
        stats = render_recording(
            path, out, fps=fps, speedup=speedup, scale=scale, max_frames=max_frames
        )
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        fail(str(exc))
    typer.echo(
        f"wrote {stats.path}: {stats.frames} frames, {stats.width}x{stats.height}, "
        f"{stats.sim_span_s:.0f} simulated s, in {stats.seconds:.1f} s"
    )


@app.command("export-ros")
def export_ros_cmd(
    recording: Annotated[
        Path,
        typer.Argument(help="An MCAP recording, or a folder holding one (e.g. a results folder)."),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="The rosbag2 folder (must not exist).")],
) -> None:
    """Export a recorded run as a ROS 2 bag: /map, /<robot>/pose and /<robot>/path."""
    from rgx.recording.reader import find_recording
    from rgx.recording.rosbag import export_rosbag

    try:
        stats = export_rosbag(find_recording(recording), out)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        fail(str(exc))
    counts = ", ".join(f"{t} {n}" for t, n in sorted(stats.messages.items()))
    typer.echo(f"wrote {stats.path}: {counts}")
