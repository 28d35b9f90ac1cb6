"""Precompiling the kernels: when numba's cache counts as cold, and what is run then."""

from __future__ import annotations

import asyncio
import importlib
import logging
import sys
import textwrap
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rgx.cli import app
from rgx.evaluation import precompile as pc
from rgx.team.launch import precompile_kernels


def _kernel_module(folder: Path, name: str, body: str) -> object:
    (folder / f"{name}.py").write_text(
        textwrap.dedent(
            f"""
            from numba import njit

            @njit(cache=True)
            def twice(x):
                return {body}

            @njit(cache=True)
            def thrice(x):
                return 3 * x
            """
        )
    )
    sys.modules.pop(name, None)
    return importlib.import_module(name)


def test_a_kernel_is_cold_until_it_runs_and_again_once_its_source_changes(
    tmp_path, monkeypatch
) -> None:
    monkeypatch.syspath_prepend(str(tmp_path))
    probe = "rgx_probe_kernels"
    module = _kernel_module(tmp_path, probe, "2 * x")
    monkeypatch.setattr(pc, "KERNEL_MODULES", (module,))
    assert pc.cold_kernels() == [f"{probe}.twice", f"{probe}.thrice"]
    assert module.twice(3) == 6  # compiled, and written to the cache beside the module
    assert pc.cold_kernels() == [f"{probe}.thrice"]  # the one not called yet stays cold
    assert module.thrice(3) == 9
    assert pc.cold_kernels() == []
    # A fresh process (here: a fresh import of the same file) finds the machine code on disk.
    sys.modules.pop(probe)
    monkeypatch.setattr(pc, "KERNEL_MODULES", (importlib.import_module(probe),))
    assert pc.cold_kernels() == []
    # An edit (an upgrade) makes the cached code stale: every kernel of the module is cold.
    changed = _kernel_module(tmp_path, probe, "x + x + 0")
    monkeypatch.setattr(pc, "KERNEL_MODULES", (changed,))
    assert pc.cold_kernels() == [f"{probe}.twice", f"{probe}.thrice"]
    sys.modules.pop(probe, None)


def test_the_kernels_no_run_calls_are_rgx_kernels() -> None:
    # A renamed kernel would otherwise drop out of the exemption silently (and count cold).
    names = {name for name, _ in pc._kernels()}
    assert names >= pc.NOT_IN_A_RUN
    assert len(names) > 30


def test_unreadable_cache_internals_count_as_cold(monkeypatch) -> None:
    def moved() -> tuple[object, ...]:
        raise AttributeError("numba moved its cache")

    monkeypatch.setattr(pc, "_machine", moved)
    cold = pc.cold_kernels()
    assert len(cold) > 30 and "rgx.algo.descent._descend" in cold


def test_nothing_runs_when_the_cache_is_warm_and_every_episode_when_it_is_cold(
    monkeypatch,
) -> None:
    ran: list[str] = []
    monkeypatch.setattr(pc, "run_once", lambda spec: ran.append(spec.method))
    monkeypatch.setattr(pc, "cold_kernels", list)
    done = pc.precompile()
    assert ran == [] and done.cold == ()
    assert done.describe() == "rgx's kernels are compiled already (numba's cache)"
    forced = pc.precompile(force=True)
    assert ran == ["rgx", "gre"] and forced.cold
    monkeypatch.setattr(pc, "cold_kernels", lambda: ["rgx.algo.descent._descend"])
    ran.clear()
    cold = pc.precompile()
    assert ran == ["rgx", "gre"] and cold.cold == ("rgx.algo.descent._descend",)
    assert cold.describe().startswith("compiled ")


def test_the_episodes_are_tiny_and_call_no_clock() -> None:
    # Seconds of work on a warm cache, and the same work on any machine.
    for spec in pc.episodes():
        assert spec.compute_time == "ignored" and spec.time_cap_s <= 30 and spec.robots <= 2


def test_rgx_precompile_says_what_it_did(monkeypatch) -> None:
    monkeypatch.setattr(pc, "cold_kernels", list)
    result = CliRunner().invoke(app, ["precompile"])
    assert result.exit_code == 0, result.output
    assert "compiled already" in result.output


def test_a_team_goes_on_when_precompiling_fails(tmp_path, caplog) -> None:
    # `false` ignores its arguments and exits 1: the team logs it and starts the nodes.
    with caplog.at_level(logging.WARNING, logger="rgx.team"):
        asyncio.run(precompile_kernels(tmp_path, "false"))
    assert "precompiling the kernels failed (exit 1" in caplog.text
    assert (tmp_path / "precompile.log").is_file()


def test_a_cancelled_precompile_leaves_no_process_behind(tmp_path) -> None:
    script = tmp_path / "slow"
    pid_file = tmp_path / "pid"
    script.write_text(f"#!/bin/sh\necho $$ > {pid_file}\nexec sleep 60\n")
    script.chmod(0o755)

    async def cancel_it() -> None:
        task = asyncio.create_task(precompile_kernels(tmp_path, str(script)))
        for _ in range(200):
            await asyncio.sleep(0.05)
            if pid_file.exists() and pid_file.read_text().strip():
                break
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(cancel_it())
    pid = int(pid_file.read_text())
    assert not Path(f"/proc/{pid}").exists()


def test_a_benchmark_run_compiles_before_it_starts_its_clock(monkeypatch) -> None:
    from rgx.evaluation import bench

    events: list[str] = []

    def fake_precompile() -> pc.Precompiled:
        events.append("precompile")
        return pc.Precompiled(("rgx.algo.descent._descend",), 3, 0, 0.1)

    def fake_run(spec: object, arena: object, record: object = None) -> object:
        events.append("run")
        raise RuntimeError("stop here")

    monkeypatch.setattr(bench, "precompile", fake_precompile)
    monkeypatch.setattr(bench, "run_once", fake_run)
    with pytest.raises(RuntimeError, match="stop here"):
        bench.run_spec(pc.episodes()[0], object())
    assert events == ["precompile", "run"]


def test_rgx_precompile_announces_the_compiling_only_when_it_compiles(monkeypatch, capsys) -> None:
    monkeypatch.setattr(pc, "run_once", lambda spec: None)
    monkeypatch.setattr(pc, "cold_kernels", list)
    pc.main()
    warm = capsys.readouterr()
    assert pc.ANNOUNCEMENT not in warm.err and "compiled already" in warm.out
    monkeypatch.setattr(pc, "cold_kernels", lambda: ["rgx.algo.descent._descend"])
    pc.main()
    cold = capsys.readouterr()
    assert pc.ANNOUNCEMENT in cold.err and cold.out.startswith("compiled ")
