"""Factor-graph bookkeeping: DROID-style edge proposal, retirement to inactive edges, mask weighting."""
import torch

from dgslam.frontend.cells import depth_to_cell_disparity, mask_to_cells, masked_weight
from dgslam.frontend.factor_graph import EdgeData, FactorGraph, limit_new_pairs, select_proximity_edges


def test_neighbour_edges_only_when_nothing_is_close():
    t = 8
    dist = torch.full((3, t), float("inf"))
    es = select_proximity_edges(t, 5, 0, dist, [], radius=1, nms=1, thresh=10.0, max_factors=100)
    want = set()
    for i in range(5, 8):
        for j in range(i - 2, i):
            want |= {(i, j), (j, i)}
    assert set(es) == want


def test_proximity_edges_by_increasing_distance_and_capped():
    t = 10
    dist = torch.arange(3 * t, dtype=torch.float64).reshape(3, t) * 0.1  # smaller = older targets of the first source
    es = select_proximity_edges(t, 7, 0, dist, [], radius=1, nms=0, thresh=100.0, max_factors=12)
    prox = [e for e in es if abs(e[0] - e[1]) > 2]
    assert prox[0] == (7, 0) and prox[1] == (0, 7)  # the smallest distance comes first
    assert len(es) <= 12 + 2
    # a threshold below every distance adds no proximity edge
    es2 = select_proximity_edges(t, 7, 0, dist + 50, [], radius=1, nms=0, thresh=10.0, max_factors=12)
    assert all(abs(i - j) <= 2 for i, j in es2)
    # deterministic
    assert es == select_proximity_edges(t, 7, 0, dist, [], radius=1, nms=0, thresh=100.0, max_factors=12)


def test_graph_retires_oldest_to_inactive_and_removes_frames():
    g = FactorGraph(max_factors=4, max_age=3, device=torch.device("cpu"))
    dropped = []
    g.add([(0, 1), (1, 0), (1, 2), (2, 1)], lambda i, j: dropped.extend(zip(i.tolist(), j.tolist())), remove_old=True)
    g.age[:2] = 5  # the first two are old
    g.last = EdgeData(g.ii.clone(), g.jj.clone(), torch.arange(4.0)[:, None, None, None].expand(4, 2, 2, 2),
                      torch.ones(4, 2, 2, 2))
    g.add([(2, 3), (3, 2)], lambda i, j: dropped.extend(zip(i.tolist(), j.tolist())), remove_old=True)
    assert len(g) == 4 and set(dropped) == {(0, 1), (1, 0)}
    assert set(zip(g.ii_inac.tolist(), g.jj_inac.tolist())) == {(0, 1), (1, 0)}
    assert torch.equal(g.target_inac[:, 0, 0, 0], torch.tensor([0.0, 1.0]))
    assert g.inactive_within({0, 1}).all() and not g.inactive_within({1, 2}).any()
    g.remove_frame(1, lambda i, j: None)
    assert set(zip(g.ii.tolist(), g.jj.tolist())) == {(2, 3), (3, 2)} and g.ii_inac.numel() == 0


def test_masks_and_depths_on_the_grid():
    m = torch.ones(16, 24)
    m[0:8, 0:4] = 0  # half of cell (0, 0) dynamic
    m[8:16, 8:16] = 0  # cell (1, 1) dynamic
    cells = mask_to_cells(m, min_static=0.6, erode_cells=0)
    assert cells.shape == (2, 3)
    assert cells[0, 0] == 0 and cells[1, 1] == 0 and cells[0, 2] == 1
    assert mask_to_cells(m, min_static=0.4, erode_cells=0)[0, 0] == 0.5
    assert mask_to_cells(m, 0.6, erode_cells=1).max() == 0  # 2 x 3 grid: every cell neighbours a dynamic one
    w = torch.ones(1, 2, 3, 2)
    out = masked_weight(w, cells[None].double(), torch.tensor([0]))
    assert torch.equal(out[0, ..., 0], cells.double())
    d = torch.full((16, 24), 2.0)
    d[0:8, 8:16] = 0  # no readings
    d[8:16, 16:20] = 4.0  # a depth edge inside the cell
    prior, init = depth_to_cell_disparity(d, 0.5, 0.1, 0.1)
    assert prior[0, 0] == 0.5 and prior[0, 1] == 0 and init[0, 1] == 0
    assert prior[1, 2] == 0 and abs(float(init[1, 2]) - 0.375) < 1e-6


def test_inactive_store_keeps_the_newest_retired_up_to_max_inactive():
    """max_inactive bounds the inactive store: after three retirements of two edges each with a bound of 3, the three
    newest retired remain (their frozen targets with them); a re-retired pair moves to the newest end."""
    g = FactorGraph(max_factors=2, max_age=100, device=torch.device("cpu"), max_inactive=3)
    drop = lambda i, j: None  # noqa: E731
    for n, pairs in enumerate([[(0, 1), (1, 0)], [(1, 2), (2, 1)], [(2, 3), (3, 2)], [(3, 4), (4, 3)]]):
        g.add(pairs, drop, remove_old=True)
        g.last = EdgeData(g.ii.clone(), g.jj.clone(), torch.full((2, 1, 1, 2), float(n)), torch.ones(2, 1, 1, 2))
    # retired in order: (0,1),(1,0) [t=0], (1,2),(2,1) [t=1], (2,3),(3,2) [t=2]; the bound keeps the last three
    assert list(zip(g.ii_inac.tolist(), g.jj_inac.tolist())) == [(2, 1), (2, 3), (3, 2)]
    assert g.target_inac[:, 0, 0, 0].tolist() == [1.0, 2.0, 2.0]
    unbounded = FactorGraph(max_factors=2, max_age=100, device=torch.device("cpu"))
    for n, pairs in enumerate([[(0, 1), (1, 0)], [(1, 2), (2, 1)], [(2, 3), (3, 2)], [(3, 4), (4, 3)]]):
        unbounded.add(pairs, drop, remove_old=True)
        unbounded.last = EdgeData(unbounded.ii.clone(), unbounded.jj.clone(), torch.full((2, 1, 1, 2), float(n)),
                                  torch.ones(2, 1, 1, 2))
    assert unbounded.ii_inac.numel() == 6


def _brute_limit(es, known, budget, keep):
    """The rule read literally: walk the unordered pairs in order of first appearance; a pair that is kept by
    ``keep`` or known both ways costs nothing; the others are kept while fewer than ``budget`` were kept."""
    firsts = []
    for i, j in es:
        if frozenset((i, j)) not in firsts:
            firsts.append(frozenset((i, j)))
    kept, spent = set(), 0
    for key in firsts:
        i, j = tuple(key)
        free = keep(i, j) or keep(j, i) or (known(i, j) and known(j, i))
        if free or budget < 0 or spent < budget:
            kept.add(key)
            spent += 0 if free else 1
    return [(i, j) for i, j in es if frozenset((i, j)) in kept]


def test_limit_new_pairs_against_brute_force():
    gen = torch.Generator().manual_seed(3)
    for trial in range(200):
        t = int(torch.randint(4, 14, (1,), generator=gen))
        dist = torch.rand(5, t, generator=gen) * 12
        es = select_proximity_edges(t, max(t - 5, 0), 0, dist[: t - max(t - 5, 0)], [], radius=1, nms=0, thresh=8.0,
                                    max_factors=40)
        have = {(i, j) for i, j in es if torch.rand(1, generator=gen) < 0.4}
        have |= {(j, i) for i, j in have}
        budget = int(torch.randint(-1, 5, (1,), generator=gen))
        known = lambda i, j: (i, j) in have  # noqa: E731
        keep = lambda i, j: max(i, j) == t - 1 and min(i, j) >= t - 3  # noqa: E731
        got = limit_new_pairs(es, known, budget, keep)
        assert got == _brute_limit(es, known, budget, keep), trial
        fresh = {frozenset(p) for p in got if not keep(*p) and not known(*p)}
        assert budget < 0 or len(fresh) <= budget
        assert all((j, i) in got for i, j in got)  # both directions together


def test_limit_new_pairs_keeps_nearest_first():
    # proximity pairs come in order of distance: with budget 1 only the nearest new one is kept
    es = [(3, 2), (2, 3), (3, 0), (0, 3), (2, 0), (0, 2)]
    got = limit_new_pairs(es, lambda i, j: False, 1, lambda i, j: False)
    assert got == [(3, 2), (2, 3)]
    got = limit_new_pairs(es, lambda i, j: {i, j} == {3, 2}, 1, lambda i, j: False)
    assert got == [(3, 2), (2, 3), (3, 0), (0, 3)]
    assert limit_new_pairs(es, lambda i, j: False, -1, lambda i, j: False) == es
