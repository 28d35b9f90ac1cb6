"""Faults as users meet them: real processes on a real Zenoh router, killed, hung and
restarted by ``rgx team --fault`` while the team explores (slow)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from .test_team import run_team

pytestmark = [pytest.mark.slow, pytest.mark.processes]

TEAM = ("--map", "grid", "--robots", "3", "--speed", "10", "--no-progress")


def faulty_team(out: Path, *faults: str, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    args = [*TEAM, *extra]
    for f in faults:
        args += ["--fault", f]
    r = run_team(out, *args, timeout=300.0)
    assert r.returncode == 0, r.stderr[-3000:]
    m: dict[str, Any] = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "complete"
    assert m["explored_share_of_observable"] >= 0.99, m["explored_share_of_observable"]
    return m


def log(out: Path, name: str) -> str:
    return (out / "logs" / f"{name}.log").read_text()


def replans_after_loss(center_log: str, robot: str) -> list[str]:
    return re.findall(rf"plan \d+: .*\({robot} lost[;)]", center_log)


@pytest.mark.parametrize(("action", "extra"), [("kill", ("--secure",)), ("stop", ())])
def test_a_dead_or_hung_client_is_dropped_and_the_others_finish_the_map(tmp_path, action, extra):
    # The killed client's team runs secure (TLS, access rules): one run covers both.
    out = tmp_path / "run"
    m = faulty_team(out, f"{action}:r2@25", extra=extra)
    (ev,) = [e for e in m["faults"] if e["event"] == action]
    # SIGKILL: the token goes at once; SIGSTOP: at the 1 s Zenoh lease.
    assert ev["center_noticed_after_s"] <= 2.0, ev
    center = log(out, "center")
    assert "robot r2 lost (client liveliness)" in center
    assert replans_after_loss(center, "r2"), "a plan without r2 follows"
    assert m["exit_codes"]["client-r2"] == (-9 if action == "kill" else 0)
    assert all(code == 0 for name, code in m["exit_codes"].items() if name != "client-r2")
    if "--secure" in extra:
        assert not any(p.name.endswith((".pem", ".key")) for p in out.rglob("*")), "no secrets"


def test_clients_that_come_back_rejoin_and_are_planned_for(tmp_path):
    # Two faults in one team: r2 hangs for 40 s (SIGSTOP, then SIGCONT), r3 is killed and
    # started again 10 s later.
    out = tmp_path / "run"
    m = faulty_team(out, "stop:r2@25+40", "restart:r3@25+10")
    center = log(out, "center")
    for robot in ("r2", "r3"):
        lost = center.index(f"robot {robot} lost")
        back = center.index(f"robot {robot} rejoined (client liveliness)", lost)
        replanning = re.search(r"replanning with ([r\d, ]+)", center[back:])
        assert replanning is not None and robot in replanning.group(1).split(", ")
        assert re.search(rf"plan \d+: .*\(.*{robot} rejoined", center[back:]), robot
    events = [e for e in m["faults"] if e["event"] in ("stop", "restart")]
    assert len(events) == 2
    for ev in events:
        assert ev["token_back_after_s"] > ev["token_gone_after_s"], ev


def test_a_restarted_center_takes_over_and_the_exploration_completes(tmp_path):
    out = tmp_path / "run"
    m = faulty_team(out, "restart:center@25+10")
    restarted = log(out, "center.1")
    assert "taking over a running exploration" in restarted
    for robot in ("r1", "r2", "r3"):  # nothing was sent again: it asked for each map
        assert f"map {robot}: the whole map from its sender" in restarted, robot
    plans = re.findall(r"plan \d+: (\d+) regions", restarted)
    assert plans, "the new center plans"
    assert re.search(r"exploration complete at t=", restarted)
    assert m["exit_codes"]["center#1"] == -9 and m["exit_codes"]["center"] == 0


def test_without_a_center_the_clients_explore_on_their_own_to_the_end(tmp_path):
    out = tmp_path / "run"
    m = faulty_team(out, "kill:center@25")
    for r in ("r1", "r2", "r3"):
        client = log(out, f"client-{r}")
        assert "the center is gone" in client and "exploring on my own" in client
        alone = client.index("exploring on my own")
        for mate in {"r1", "r2", "r3"} - {r}:  # subscribed only now: each map comes whole
            assert f"map {mate}: the whole map from its sender" in client[alone:], (r, mate)
    assert m["exploration_time_s"] is not None
