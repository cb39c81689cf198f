"""Per-frame histories pickled as a few arrays (dgslam.utils.packed): exact round trips, few objects."""
import io
import pickle

import numpy as np
import torch

from dgslam.utils import packed


class _Counting(pickle.Pickler):
    def __init__(self, f):
        super().__init__(f, protocol=pickle.HIGHEST_PROTOCOL)
        self.n = 0

    def persistent_id(self, obj):
        self.n += 1
        return None


def _objects(obj) -> int:
    p = _Counting(io.BytesIO())
    p.dump(obj)
    return p.n


def test_tensor_dict_round_trip_is_exact_and_keeps_order():
    g = torch.Generator().manual_seed(0)
    d = {int(k): torch.randn(4, 4, dtype=torch.float64, generator=g) for k in [5, 2, 9, 100, 7]}
    back = packed.unpack_tensor_dict(pickle.loads(pickle.dumps(packed.pack_tensor_dict(d))))
    assert list(back) == list(d)
    for k in d:
        assert back[k].dtype == d[k].dtype and torch.equal(back[k], d[k])
    assert packed.unpack_tensor_dict(packed.pack_tensor_dict({})) == {}


def test_mixed_or_grad_lists_pass_through_unchanged():
    mixed = [torch.zeros(4, 4), torch.zeros(3)]
    assert packed.pack_tensors(mixed) == mixed
    g = [torch.zeros(2, requires_grad=True)]
    assert packed.unpack_tensors(packed.pack_tensors(g))[0] is g[0]


def test_int_dict_round_trip():
    d = {3: 0, 1: 1, 10: 2}
    back = packed.unpack_int_dict(packed.pack_int_dict(d))
    assert back == d and list(back) == list(d)
    assert packed.unpack_int_dict(packed.pack_int_dict({})) == {}


def test_a_long_history_pickles_as_a_few_objects():
    d = {i: torch.eye(4, dtype=torch.float64) * i for i in range(3000)}
    assert _objects(d) > 3000
    assert _objects(packed.pack_tensor_dict(d)) < 100  # a stacked tensor and an index array, whatever the length


def test_frontend_state_packs_its_histories_into_a_few_arrays():
    """Frontend.state_dict(): the tracked frames and the anchors of a long run are a few arrays, and come back exact
    and in order."""
    from dgslam.frontend.config import FrontendConfig
    from dgslam.frontend.frontend import Frontend
    from dgslam.frontend.trajectory_filler import Anchor
    from dgslam.geometry.camera import Intrinsics

    intr = Intrinsics(fx=100.0, fy=100.0, cx=31.5, cy=23.5, width=64, height=48)
    fe = Frontend(FrontendConfig(), intr, torch.device("cpu"))
    g = torch.Generator().manual_seed(1)
    fe.frames = list(range(0, 6000, 2))
    fe.anchors = {f: Anchor(f - 1, torch.randn(4, 4, dtype=torch.float64, generator=g)) for f in fe.frames[1:]}
    state = fe.state_dict()
    assert _objects(state) < 200  # whatever the length of the run
    back = Frontend(FrontendConfig(), intr, torch.device("cpu"))
    back.load_state_dict(pickle.loads(pickle.dumps(state)))
    assert back.frames == fe.frames and list(back.anchors) == list(fe.anchors)
    assert all(back.anchors[f].keyframe == fe.anchors[f].keyframe and torch.equal(back.anchors[f].rel_cw, fe.anchors[f].rel_cw)
               for f in fe.anchors)
