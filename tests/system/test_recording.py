"""Recordings and live views of real teams: every node a process on a real Zenoh router,
the recording read back with the mcap packages (slow)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rgx.maps import load_map
from rgx.recording.channels import TOPIC_LOG, TOPIC_MAP, pose_topic
from rgx.recording.reader import read_recording, recording_counts
from rgx.team import free_port

pytestmark = [pytest.mark.slow, pytest.mark.processes]


def _wait_for_port(port: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    pytest.fail(f"nothing listens on port {port}")


def _wait_for_a_plan(folder: Path, timeout_s: float = 60.0) -> None:
    """Until the team's center has made its first plan (its log in the partial results)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for log in folder.glob("run.partial-*/logs/center.log"):
            if "plan 1:" in log.read_text(errors="replace"):
                return
        time.sleep(0.2)
    pytest.fail("the center made no plan")


def test_a_live_team_records_itself_and_rgx_view_records_it_too(tmp_path: Path) -> None:
    """One team, two recorders: the team's own (``--record`` inside its results folder,
    with a live view) and ``rgx view``, which joins the team's router over Zenoh once the
    team is exploring."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "run"
    rec = out / "run.mcap"
    team = subprocess.Popen(
        [sys.executable, "-m", "rgx", "team", "--map", "empty", "--robots", "2", "--speed",
         "25", "--router", endpoint, "--out", str(out), "--no-progress", "--timeout-s", "200",
         "--record", str(rec), "--live", "--live-port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    view = None
    viewed = tmp_path / "view.mcap"
    try:
        _wait_for_port(port)
        _wait_for_a_plan(tmp_path)  # rgx view comes late: the maps are under way
        view = subprocess.Popen(
            [sys.executable, "-m", "rgx", "view", "--connect", endpoint, "--port", "0",
             "--record", str(viewed), "--map", "empty", "--robots", "2"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        )  # fmt: skip
        _, team_err = team.communicate(timeout=230)
        assert team.returncode == 0, team_err[-3000:]
        view.send_signal(signal.SIGINT)
        view_out, view_err = view.communicate(timeout=30)
        assert view.returncode == 0, view_err[-3000:]
    finally:
        for p in (team, view):
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.communicate()

    # The team's own recording, named inside the results folder, is written with them.
    assert "Foxglove WebSocket, ws://127.0.0.1:" in team_err
    m = json.loads((out / "metrics.json").read_text())
    counts = recording_counts(rec)
    messages = [(x.topic, x.log_time_ns, x.message) for x in read_recording(rec)]
    assert counts == m["recording"]["messages"]
    assert m["recording"]["bytes"] == rec.stat().st_size
    assert m["recording"]["path"] == str(rec)
    assert not list(tmp_path.glob("*.partial*"))
    assert counts[pose_topic("r1")] > 20 and counts[pose_topic("r2")] > 20
    # The center's log came over the bus (log/center), and the team's own events too.
    logs = [msg for t, _, msg in messages if t == TOPIC_LOG]
    center = [x.message for x in logs if x.name == "center:rgx.center"]
    assert any(x.startswith("plan 1:") for x in center), center[:5]
    assert any("exploration complete" in x for x in center)
    assert any(x.message == "alive/client/r2 up" for x in logs if x.name == "team")
    # Stamped with simulated time: nothing after the end of the run.
    end_s = m["started_at_s"] + m["exploration_time_s"]
    assert max(lt for _, lt, _ in messages) <= (end_s + 5.0) * 1e9
    # The last recorded map is the results folder's map.
    grid = [msg for t, _, msg in messages if t == TOPIC_MAP][-1]
    final = load_map(out / "map.yaml").grid
    rows, cols = final.shape
    cells = np.frombuffer(grid.data, dtype=np.uint8).reshape(rows, cols, 5)
    np.testing.assert_array_equal(cells[..., 4].view(np.int8), final.data)
    # rgx render takes the results folder itself.
    r = subprocess.run(
        [sys.executable, "-m", "rgx", "render", str(out), "--out", str(tmp_path / "run.gif")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "frames" in r.stdout and (tmp_path / "run.gif").stat().st_size > 10_000

    # rgx view's recording, made from outside the team, which it joined late: nothing was
    # sent again for it, it asked each map's sender for the whole map.
    assert "Foxglove WebSocket, ws://127.0.0.1:" in view_err
    for source in ("r1", "r2", "global"):
        assert f"map {source}: the whole map from its sender" in view_err, source
    assert f"in {viewed}" in view_out
    seen = [(x.topic, x.log_time_ns, x.message) for x in read_recording(viewed)]
    topics = {t for t, _, _ in seen}
    assert {TOPIC_MAP, TOPIC_LOG, pose_topic("r1"), pose_topic("r2")} <= topics
    stats = [msg for t, _, msg in seen if t == "/stats"]
    assert stats[-1]["explored_share"] > 0.95  # --map gives the observable area
    assert any("plan" in msg.message for t, _, msg in seen if t == TOPIC_LOG)
