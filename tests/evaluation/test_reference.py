from dataclasses import replace

from rgx.evaluation.simrun import RunSpec, make_arena, run_once


def test_the_reference_is_built_with_the_arena_and_reported_per_run():
    spec = RunSpec(
        method="mtsp", map_name="empty", robots=2, compute_time="ignored", reference=True
    )
    arena = make_arena(spec)
    assert arena.reference_s is not None and arena.reference_s > arena.bound.time_s
    rec = run_once(spec, arena).record
    assert rec.reference_s == arena.reference_s
    assert rec.aet_over_reference == rec.aet_s / arena.reference_s
    # More robots, from the same first starts, need no longer.
    four = make_arena(replace(spec, robots=4))
    assert four.reference_s is not None and four.reference_s <= arena.reference_s
    assert make_arena(replace(spec, reference=False)).reference_s is None
