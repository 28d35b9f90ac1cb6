"""bench/variants.py's settings variants name settings that exist (a renamed setting
would otherwise make a sweep fail only when its runs start)."""

import importlib.util
from pathlib import Path

import pytest

from rgx.algo.settings import PlannerSettings
from rgx.center import CenterSettings
from rgx.client import ClientSettings

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "variants.py"


def _variants() -> dict:
    spec = importlib.util.spec_from_file_location("variants_script", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.VARIANTS


VARIANTS = _variants()


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_each_variant_builds_valid_settings(name):
    over = VARIANTS[name]
    assert set(over) <= {"planner", "local", "client", "center"}
    for part in ("planner", "local"):
        if part in over:
            assert set(over[part]) <= set(PlannerSettings.__dataclass_fields__)
            PlannerSettings(**over[part])
    CenterSettings(**over.get("center", {}))
    ClientSettings(robot="r1", **over.get("client", {}))
