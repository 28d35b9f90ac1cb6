"""A compiled greedy descent (numba) for rgx's open VRP with the makespan objective.

It minimises exactly what rgx's OR-Tools model minimises (:class:`rgx.algo.routing.
OrToolsSolver`, objective 'makespan' or 'sum'): the routes' arc costs (integer
centimetres, an empty route charged its start -> end arc, the idle cost) plus
``span_coefficient`` times the longest route's transit. Regions stay on the robots
that can reach them.

From a first solution it applies improving moves until none is left, the moves of a
classic VRP local search:

* relocate: one region, or a chain of two or three (kept or reversed), to any place of
  any route;
* exchange: two regions of any routes trade places;
* 2-opt: a stretch of one route is reversed;
* cross (2-opt*): two routes trade their tails.

Region by region, in index order and cyclically, it takes the best improving move that
moves that region first; it stops once every region in a row had none. Every move is
scored in O(1) from the routes' prefix sums, so a sweep costs O(n^2) for n regions,
where OR-Tools' own descent pays for its constraint propagation on every move scored
(seconds per move past 150 regions and 16 robots, ``bench/results/2026-12-24-session20.md``).

:func:`cheapest_insertions` is the inner loop of the makespan rule's insertion
(:func:`rgx.algo.routing.complete_routes`), the descent's other first solution.

Nothing in it depends on the clock or on chance: the same routes come out on any
machine. ``max_moves`` bounds the work when a caller needs a bound, and a deadline stops
it on the clock (a live center's guard).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit

I64Array = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_JIT: dict[str, Any] = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}

_RELOCATE, _EXCHANGE, _TWO_OPT, _CROSS = 0, 1, 2, 3
_MAX_CHAIN = 3
CHUNK_MOVES = 16
"""Moves between two looks at the clock when a descent has a deadline (a move takes
microseconds to a millisecond, so a deadline is overrun by at most a few ms)."""


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _rebuild(
    v: int,
    ext: I64Array,
    m: I64Array,
    arc: I64Array,
    tr: I64Array,
    fa: I64Array,
    ft: I64Array,
    ba: I64Array,
    bt: I64Array,
    allowed: BoolArray,
    tail_ok: BoolArray,
) -> None:
    """Prefix sums of route v (forward and backward arcs and transits) and, per robot,
    whether route v's regions from each position on may all go to that robot."""
    last = m[v] + 1
    fa[v, 0] = 0
    ft[v, 0] = 0
    ba[v, 0] = 0
    bt[v, 0] = 0
    for t in range(last):
        a, b = ext[v, t], ext[v, t + 1]
        fa[v, t + 1] = fa[v, t] + arc[a, b]
        ft[v, t + 1] = ft[v, t] + tr[a, b]
        ba[v, t + 1] = ba[v, t] + arc[b, a]
        bt[v, t + 1] = bt[v, t] + tr[b, a]
    k = allowed.shape[0]
    for w in range(k):
        ok = True
        tail_ok[v, w, last] = True
        for t in range(m[v], 0, -1):
            ok = ok and allowed[w, ext[v, t]]
            tail_ok[v, w, t] = ok


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _top3(length: I64Array) -> tuple[int, int, int]:
    """The indices of the three longest routes (-1 where there are fewer)."""
    a, b, c = -1, -1, -1
    for v in range(length.shape[0]):
        x = length[v]
        if a < 0 or x > length[a]:
            a, b, c = v, a, b
        elif b < 0 or x > length[b]:
            b, c = v, b
        elif c < 0 or x > length[c]:
            c = v
    return a, b, c


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _max_except(length: I64Array, top: tuple[int, int, int], v: int, u: int) -> int:
    for w in top:
        if w >= 0 and w != v and w != u:
            return int(length[w])
    return 0


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _descend(
    arc: I64Array,
    tr: I64Array,
    allowed: BoolArray,
    ext: I64Array,
    m: I64Array,
    coef: int,
    max_moves: int,
    state: I64Array,
) -> int:
    """Improve the routes in ``ext``/``m`` in place; returns the number of moves made.

    ``state``: (the region whose turn is next, how many regions in a row had no improving
    move), read at the start and written at the end, so that a descent stopped by
    ``max_moves`` goes on exactly where it stopped; the routes are a local optimum when
    the count reaches the number of regions."""
    k = ext.shape[0]
    width = ext.shape[1]
    n = allowed.shape[1]
    fa = np.zeros((k, width), dtype=np.int64)
    ft = np.zeros((k, width), dtype=np.int64)
    ba = np.zeros((k, width), dtype=np.int64)
    bt = np.zeros((k, width), dtype=np.int64)
    tail_ok = np.zeros((k, k, width), dtype=np.bool_)
    for v in range(k):
        _rebuild(v, ext, m, arc, tr, fa, ft, ba, bt, allowed, tail_ok)
    length = np.zeros(k, dtype=np.int64)
    for v in range(k):
        length[v] = ft[v, m[v] + 1]
    where_v = np.full(n, -1, dtype=np.int64)
    where_i = np.full(n, -1, dtype=np.int64)
    buf_a = np.empty(width, dtype=np.int64)
    buf_b = np.empty(width, dtype=np.int64)
    chain = np.empty(_MAX_CHAIN, dtype=np.int64)
    moves = 0
    region = state[0]
    since = state[1]
    # Regions in turn, cyclically; the routes are a local optimum once n regions in a
    # row had no improving move.
    while since < n and moves < max_moves:
        here = region
        region = (region + 1) % n
        since += 1
        # Where the region is now (the routes change as moves are made).
        for v in range(k):
            for t in range(1, m[v] + 1):
                where_v[ext[v, t]] = v
                where_i[ext[v, t]] = t
        v = where_v[here]
        if v < 0:
            continue  # no robot's route has it (unreachable by all)
        i = where_i[here]
        top = _top3(length)
        cur_max = length[top[0]]
        ev = ext[v]
        mv = m[v]
        best = -1  # the best move's score must be < 0
        best_kind, best_u, best_p, best_len, best_rev = -1, -1, -1, -1, -1
        best_score = np.int64(0)
        # -- relocate a chain of 1..3 regions starting at i (kept or reversed) --
        for seg in range(1, _MAX_CHAIN + 1):
            j_end = i + seg - 1  # last position of the chain
            if j_end > mv:
                break
            prev, nxt = ev[i - 1], ev[j_end + 1]
            first, last = ev[i], ev[j_end]
            in_a = fa[v, j_end] - fa[v, i]
            in_t = ft[v, j_end] - ft[v, i]
            rin_a = ba[v, j_end] - ba[v, i]
            rin_t = bt[v, j_end] - bt[v, i]
            rem_a = arc[prev, nxt] - arc[prev, first] - arc[last, nxt] - in_a
            rem_t = tr[prev, nxt] - tr[prev, first] - tr[last, nxt] - in_t
            for u in range(k):
                if not tail_ok[v, u, i] and u != v:
                    # Some region of the chain may not go to u (tail_ok covers the
                    # route's whole tail: check the chain alone).
                    ok = True
                    for t in range(i, j_end + 1):
                        if not allowed[u, ev[t]]:
                            ok = False
                            break
                    if not ok:
                        continue
                eu = ext[u]
                for rev in range(2 if seg > 1 else 1):
                    if rev == 0:
                        h, tl, s_a, s_t = first, last, in_a, in_t
                    else:
                        h, tl, s_a, s_t = last, first, rin_a, rin_t
                    for p in range(m[u] + 1):
                        if u == v and p >= i - 1 and p <= j_end:
                            continue
                        a, b = eu[p], eu[p + 1]
                        ins_a = arc[a, h] + s_a + arc[tl, b] - arc[a, b]
                        ins_t = tr[a, h] + s_t + tr[tl, b] - tr[a, b]
                        if u == v:
                            d_a = rem_a + ins_a
                            new_v = length[v] + rem_t + ins_t
                            new_max = max(_max_except(length, top, v, v), new_v)
                        else:
                            d_a = rem_a + ins_a
                            new_v = length[v] + rem_t
                            new_u = length[u] + ins_t
                            new_max = max(_max_except(length, top, v, u), new_v, new_u)
                        score = d_a + coef * (new_max - cur_max)
                        if score < best_score:
                            best_score = score
                            best = 1
                            best_kind, best_u, best_p, best_len, best_rev = (
                                _RELOCATE,
                                u,
                                p,
                                seg,
                                rev,
                            )
        # -- exchange with any other region --
        x = ev[i]
        xa, xb = ev[i - 1], ev[i + 1]
        for u in range(k):
            if not allowed[u, x]:
                continue
            eu = ext[u]
            for j in range(1, m[u] + 1):
                if u == v and (j == i or j == i - 1 or j == i + 1):
                    continue
                y = eu[j]
                if not allowed[v, y]:
                    continue
                ya, yb = eu[j - 1], eu[j + 1]
                dv_a = arc[xa, y] + arc[y, xb] - arc[xa, x] - arc[x, xb]
                dv_t = tr[xa, y] + tr[y, xb] - tr[xa, x] - tr[x, xb]
                du_a = arc[ya, x] + arc[x, yb] - arc[ya, y] - arc[y, yb]
                du_t = tr[ya, x] + tr[x, yb] - tr[ya, y] - tr[y, yb]
                if u == v:
                    new_v = length[v] + dv_t + du_t
                    new_max = max(_max_except(length, top, v, v), new_v)
                else:
                    new_max = max(
                        _max_except(length, top, v, u), length[v] + dv_t, length[u] + du_t
                    )
                score = dv_a + du_a + coef * (new_max - cur_max)
                if score < best_score:
                    best_score = score
                    best = 1
                    best_kind, best_u, best_p, best_len, best_rev = _EXCHANGE, u, j, 1, 0
        # -- 2-opt: reverse positions i..j of route v --
        for j in range(i + 1, mv + 1):
            d_a = (
                arc[ev[i - 1], ev[j]]
                + arc[ev[i], ev[j + 1]]
                + (ba[v, j] - ba[v, i])
                - arc[ev[i - 1], ev[i]]
                - arc[ev[j], ev[j + 1]]
                - (fa[v, j] - fa[v, i])
            )
            d_t = (
                tr[ev[i - 1], ev[j]]
                + tr[ev[i], ev[j + 1]]
                + (bt[v, j] - bt[v, i])
                - tr[ev[i - 1], ev[i]]
                - tr[ev[j], ev[j + 1]]
                - (ft[v, j] - ft[v, i])
            )
            new_max = max(_max_except(length, top, v, v), length[v] + d_t)
            score = d_a + coef * (new_max - cur_max)
            if score < best_score:
                best_score = score
                best = 1
                best_kind, best_u, best_p, best_len, best_rev = _TWO_OPT, v, j, 1, 0
        # -- cross: v's tail from i trades places with u's tail after position j --
        end_v = mv + 1
        for u in range(k):
            if u == v or not tail_ok[v, u, i]:
                continue
            eu = ext[u]
            end_u = m[u] + 1
            for j in range(m[u] + 1):
                if not tail_ok[u, v, j + 1]:
                    continue
                # new v: ev[0..i-1] + eu[j+1..end_u]; new u: eu[0..j] + ev[i..end_v]
                av = fa[v, i - 1] + arc[ev[i - 1], eu[j + 1]] + (fa[u, end_u] - fa[u, j + 1])
                tv = ft[v, i - 1] + tr[ev[i - 1], eu[j + 1]] + (ft[u, end_u] - ft[u, j + 1])
                au = fa[u, j] + arc[eu[j], ev[i]] + (fa[v, end_v] - fa[v, i])
                tu = ft[u, j] + tr[eu[j], ev[i]] + (ft[v, end_v] - ft[v, i])
                d_a = av + au - fa[v, end_v] - fa[u, end_u]
                new_max = max(_max_except(length, top, v, u), tv, tu)
                score = d_a + coef * (new_max - cur_max)
                if score < best_score:
                    best_score = score
                    best = 1
                    best_kind, best_u, best_p, best_len, best_rev = _CROSS, u, j, 1, 0
        if best < 0:
            continue
        # -- apply the best move --
        u, p = best_u, best_p
        if best_kind == _RELOCATE:
            seg = best_len
            j_end = i + seg - 1
            for s in range(seg):  # the chain, in the order it is inserted in
                chain[s] = ev[j_end - s] if best_rev else ev[i + s]
            # Route u anew: the chain after its old position p (on route v itself, the
            # chain leaves its place first; p lies outside it).
            eu = ext[u]
            nb = 0
            for t in range(m[u] + 2):
                if u == v and i <= t <= j_end:
                    continue
                buf_b[nb] = eu[t]
                nb += 1
                if t == p:
                    for s in range(seg):
                        buf_b[nb] = chain[s]
                        nb += 1
            if u != v:
                nv = 0
                for t in range(m[v] + 2):
                    if t < i or t > j_end:
                        buf_a[nv] = ev[t]
                        nv += 1
                for t in range(nv):
                    ext[v, t] = buf_a[t]
                m[v] -= seg
                m[u] += seg
            for t in range(nb):
                ext[u, t] = buf_b[t]
        elif best_kind == _EXCHANGE:
            y = ext[u, p]
            ext[u, p] = ext[v, i]
            ext[v, i] = y
        elif best_kind == _TWO_OPT:
            lo, hi = i, p
            while lo < hi:
                tmp = ext[v, lo]
                ext[v, lo] = ext[v, hi]
                ext[v, hi] = tmp
                lo += 1
                hi -= 1
        else:
            eu = ext[u]
            nv = 0
            for t in range(i):
                buf_a[nv] = ev[t]
                nv += 1
            for t in range(p + 1, m[u] + 2):
                buf_a[nv] = eu[t]
                nv += 1
            nb = 0
            for t in range(p + 1):
                buf_b[nb] = eu[t]
                nb += 1
            for t in range(i, m[v] + 2):
                buf_b[nb] = ev[t]
                nb += 1
            for t in range(nv):
                ext[v, t] = buf_a[t]
            for t in range(nb):
                ext[u, t] = buf_b[t]
            m[v] = nv - 2
            m[u] = nb - 2
        _rebuild(v, ext, m, arc, tr, fa, ft, ba, bt, allowed, tail_ok)
        length[v] = ft[v, m[v] + 1]
        if u != v:
            _rebuild(u, ext, m, arc, tr, fa, ft, ba, bt, allowed, tail_ok)
            length[u] = ft[u, m[u] + 1]
        moves += 1
        since = 0
    state[0] = region
    state[1] = since
    return moves


def objective_cm(
    arc: I64Array, transit: I64Array, routes: Sequence[Sequence[int]], coef: int
) -> int:
    """The model's objective of ``routes`` (region indices) in centimetres: the routes'
    arc costs plus ``coef`` times the longest transit (see the module docstring)."""
    n = arc.shape[0] - len(routes) - 1
    end = arc.shape[0] - 1
    total, longest = 0, 0
    for v, q in enumerate(routes):
        stops = [n + v, *q, end]
        total += int(sum(arc[a, b] for a, b in itertools.pairwise(stops)))
        length = int(sum(transit[a, b] for a, b in itertools.pairwise(stops)))
        longest = max(longest, length)
    return total + coef * longest


def descend(
    arc: I64Array,
    transit: I64Array,
    allowed: BoolArray,
    routes: Sequence[Sequence[int]],
    coef: int,
    max_moves: int | None = None,
    deadline: float | None = None,
) -> tuple[list[list[int]], int]:
    """``routes`` (region indices per robot) improved until no move improves them, and
    the number of moves made (at most ``max_moves``).

    ``arc`` and ``transit``: (n + k + 1)^2 integer costs over the n regions, then the k
    robots' starts, then the one route end. ``allowed``: (k, n), which robot may take
    which region; the routes given must respect it, and every region that some robot may
    take must be on exactly one route (the routes that come out keep both).

    ``deadline`` (a :func:`time.perf_counter` time): the descent also ends at the first
    check of the clock past it, every :data:`CHUNK_MOVES` moves. Until then it makes the
    same moves as without a deadline (it goes on exactly where it stopped); None: no
    clock at all, so the result is a function of the inputs alone.
    """
    k, n = allowed.shape
    size = n + k + 1
    if arc.shape != (size, size) or transit.shape != (size, size):
        raise ValueError(f"cost matrices must be {size} x {size} for {n} regions and {k} robots")
    if len(routes) != k:
        raise ValueError(f"need one route per robot ({k}), got {len(routes)}")
    seen = np.zeros(n, dtype=bool)
    for v, q in enumerate(routes):
        for j in q:
            if not 0 <= j < n or seen[j] or not allowed[v, j]:
                raise ValueError(f"route {v} has region {j}: out of range, repeated or not allowed")
            seen[j] = True
    ext = np.full((k, n + 2), size - 1, dtype=np.int64)
    m = np.zeros(k, dtype=np.int64)
    for v, q in enumerate(routes):
        ext[v, 0] = n + v
        ext[v, 1 : len(q) + 1] = q
        ext[v, len(q) + 1] = size - 1
        m[v] = len(q)
    left = np.iinfo(np.int64).max if max_moves is None else int(max_moves)
    costs = (
        np.ascontiguousarray(arc, dtype=np.int64),
        np.ascontiguousarray(transit, dtype=np.int64),
        np.ascontiguousarray(allowed, dtype=np.bool_),
    )
    state = np.zeros(2, dtype=np.int64)
    made = 0
    while True:
        chunk = left if deadline is None else min(left, CHUNK_MOVES)
        did = int(_descend(*costs, ext, m, int(coef), chunk, state))
        made += did
        left -= did
        if state[1] >= n or left <= 0:
            break
        if deadline is not None and time.perf_counter() >= deadline:
            break
    return [[int(x) for x in ext[v, 1 : m[v] + 1]] for v in range(k)], made


@njit(**_JIT)  # type: ignore[untyped-decorator]
def _insertions(
    arc: FloatArray,
    reach: npt.NDArray[np.bool_],
    slot_from: I64Array,
    slot_to: I64Array,
    slot_robot: I64Array,
    slots: int,
    cost: FloatArray,
    missing: I64Array,
    coef: float,
    robot_out: I64Array,
    position_out: I64Array,
) -> None:
    k = cost.shape[0]
    for m in range(missing.shape[0]):
        j = missing[m]
        # numpy's argmax and max, NaN included (a route through a forbidden arc).
        top = 0
        for v in range(1, k):
            if cost[top] != cost[top]:
                break
            if cost[v] > cost[top] or cost[v] != cost[v]:
                top = v
        second = 0.0
        for v in range(k):
            if v != top and (cost[v] > second or cost[v] != cost[v]):
                second = cost[v]
                if second != second:
                    break
        place = -1
        best = np.inf
        best_delta = 0.0
        for i in range(slots):
            v = slot_robot[i]
            a, b = slot_from[i], slot_to[i]
            delta = arc[a, j] + arc[j, b] - arc[a, b]
            if delta != delta:
                delta = np.inf  # a forbidden arc replaced by another
            if not reach[v, j]:
                grown = np.inf
            else:
                others = second if v == top else cost[top]
                mine = cost[v] + delta
                larger = others if others > mine or others != others else mine
                grown = coef * larger + delta
            if grown != grown:  # numpy's argmin takes the first NaN
                place, best_delta = i, delta
                break
            if grown < best or (place < 0 and grown == best):
                place, best, best_delta = i, grown, delta
        v = slot_robot[place]
        first = place
        while first > 0 and slot_robot[first - 1] == v:
            first -= 1
        robot_out[m] = v
        position_out[m] = place - first
        cost[v] += best_delta
        # The place's arc a -> b becomes a -> j -> b: shift the later places by one.
        for i in range(slots, place + 1, -1):
            slot_from[i] = slot_from[i - 1]
            slot_to[i] = slot_to[i - 1]
            slot_robot[i] = slot_robot[i - 1]
        slot_from[place + 1] = j
        slot_to[place + 1] = slot_to[place]
        slot_robot[place + 1] = v
        slot_to[place] = j
        slots += 1


def cheapest_insertions(
    arc: FloatArray,
    reach: npt.NDArray[np.bool_],
    routes: Sequence[Sequence[int]],
    cost: FloatArray,
    missing: I64Array,
    coef: float,
) -> list[tuple[int, int]]:
    """Where the makespan rule inserts each region of ``missing``, in that order: the
    (robot, position in its route) whose arc a -> b, turned into a -> j -> b, grows
    ``coef`` x the longest route + the total least (ties: the first robot, the first
    place; a region no robot can reach goes to the first place).

    ``arc`` is (n + k, n + 1): rows the regions then the robots' starts, columns the
    regions then the route end. ``cost`` holds each route's cost (metres) and is not
    changed. Exactly the float operations of the numpy form it replaces, in the same
    order (``tests/algo/test_routing.py`` keeps that form as the reference)."""
    n = arc.shape[1] - 1
    k = len(routes)
    frm: list[int] = []
    to: list[int] = []
    owner: list[int] = []
    for v, q in enumerate(routes):
        stops = [n + v, *q, n]
        frm += stops[:-1]
        to += stops[1:]
        owner += [v] * (len(stops) - 1)
    slots = len(frm)
    room = slots + missing.shape[0]
    slot_from = np.zeros(room, dtype=np.int64)
    slot_to = np.zeros(room, dtype=np.int64)
    slot_robot = np.zeros(room, dtype=np.int64)
    slot_from[:slots], slot_to[:slots], slot_robot[:slots] = frm, to, owner
    robot_out = np.zeros(missing.shape[0], dtype=np.int64)
    position_out = np.zeros(missing.shape[0], dtype=np.int64)
    assert cost.shape == (k,)
    _insertions(
        np.ascontiguousarray(arc, dtype=np.float64),
        np.ascontiguousarray(reach, dtype=np.bool_),
        slot_from,
        slot_to,
        slot_robot,
        slots,
        np.array(cost, dtype=np.float64),
        np.ascontiguousarray(missing, dtype=np.int64),
        float(coef),
        robot_out,
        position_out,
    )
    return [(int(v), int(p)) for v, p in zip(robot_out, position_out, strict=True)]
