"""The fast paths of the environments' per-step work give exactly what the general paths give.

Each fast path (issue 9: the environment's own overhead) is compared here with the general code it
short-cuts, on inputs where both apply, and on inputs where the fast path must step aside.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium.vector import VectorEnv

from envs.core.vector import stack_infos


class _Batcher(VectorEnv):
    """Just enough of a VectorEnv to run gymnasium's own ``_add_info``."""

    def __init__(self, n: int):
        self.num_envs = n


def _add_info_loop(per_row: list[dict]) -> dict:
    v, out = _Batcher(len(per_row)), {}
    for i, info in enumerate(per_row):
        out = v._add_info(out, info, i)
    return out


def _assert_same(a, b) -> None:
    """Equal structure, types, dtypes and values, through dicts and object arrays."""
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert list(a) == list(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        if a.dtype == object:
            for x, y in zip(a.ravel(), b.ravel(), strict=True):
                _assert_same(x, y)
        else:
            assert np.array_equal(a, b)
    else:
        assert a == b


def _rows(n: int, rng: np.random.Generator) -> list[dict]:
    return [
        {
            "pixel": rng.integers(0, 64, 2),
            "estimate": rng.integers(0, 64, 2),
            "is_success": bool(rng.random() < 0.5),
            "max_tracking_error_px": float(rng.random()),
            "steps": int(rng.integers(0, 9)),
        }
        for _ in range(n)
    ]


def teststack_infos_equal_gymnasium_add_info():
    rng = np.random.default_rng(0)
    for n in (1, 3, 8):
        rows = _rows(n, rng)
        fast = stack_infos(rows)
        assert fast is not None
        _assert_same(fast, _add_info_loop(rows))
        # later rows in another key order: gymnasium orders by the first row
        shuffled = [rows[0]] + [dict(reversed(list(r.items()))) for r in rows[1:]]
        _assert_same(stack_infos(shuffled), _add_info_loop(shuffled))
    assert stack_infos([{}, {}]) == _add_info_loop([{}, {}]) == {}
    # keys only some rows have (an idle row's {}; a reset row without the step's keys): zeros, mask False
    rows = _rows(4, rng)
    rows[0] = {}
    del rows[2]["max_tracking_error_px"], rows[2]["pixel"]
    rows[3]["extra"] = 7
    _assert_same(stack_infos(rows), _add_info_loop(rows))


@pytest.mark.parametrize(
    "change",
    [
        lambda rows: rows[1].__setitem__("sim_error", "boom"),  # a string (an object array)
        lambda rows: rows[1].__setitem__("steps", 2.5),  # int in one row, float in another
        lambda rows: rows[1].__setitem__("is_success", np.bool_(True)),  # numpy scalar
        lambda rows: rows[1].__setitem__("pixel", np.zeros(3, np.int64)),  # another shape
        lambda rows: rows[1].__setitem__("pixel", np.zeros(2, np.int32)),  # another dtype
        lambda rows: [r.__setitem__("final_info", {"a": 1}) for r in rows],  # nested dicts
        lambda rows: [r.__setitem__("final_obs", {"a": np.zeros(2)}) for r in rows],
    ],
)
def teststack_infos_step_aside_where_gymnasium_differs(change):
    rows = _rows(3, np.random.default_rng(1))
    change(rows)
    assert stack_infos(rows) is None


def test_vector_env_infos_equal_the_row_by_row_merge():
    """Every infos dict a vector env builds (each autoreset mode) is gymnasium's row-by-row merge."""
    import envs

    for mode in ("next_step", "same_step", "disabled"):
        vec = envs.make_vec("TactileLocalization-v0", 3, filter="uniform", nthread=0, autoreset_mode=mode)
        try:
            rng = np.random.default_rng(0)
            pairs: list = []
            build = vec._infos

            def spy(per_row, build=build, pairs=pairs):
                out = build(per_row)
                pairs.append((out, _add_info_loop(per_row)))
                return out

            vec._infos = spy
            vec.reset(seed=3)
            for _ in range(12):
                vec.step(rng.integers(0, 4, 3))
            assert len(pairs) == 13
            for got, want in pairs:
                _assert_same(got, want)
        finally:
            vec.close()


def test_masked_step_tests_only_the_active_rows():
    """An inactive row whose reading would make its update non-finite neither fails the masked step nor
    changes the active rows: they equal the same step with that row's likelihood flattened to 0."""
    from tactile_bayes import HistogramFilter, ShiftTransition

    class NaNRow:
        """Row 1's likelihood is NaN everywhere; the others a fixed random map."""

        def __init__(self):
            self.maps = torch.randn(3, 8, 8, generator=torch.Generator().manual_seed(0))

        def __call__(self, observation, action, image):
            out = self.maps.clone()
            out[1] = float("nan")
            return out

    active = torch.tensor([True, False, True])
    f = HistogramFilter(ShiftTransition(), NaNRow())
    f.reset(torch.rand(3, 8, 8, generator=torch.Generator().manual_seed(2)))
    before = f.log_belief.clone()
    f.step_moves(torch.zeros(3, 5, 4, 2), torch.ones(3, 5, dtype=torch.long), active=active)
    assert torch.equal(f.log_belief[1], before[1])
    assert not f.last_degenerate.any()
    g = HistogramFilter(ShiftTransition(), lambda o, a, i: NaNRow().maps)
    g.reset(f.image)
    g.step_moves(torch.zeros(3, 5, 4, 2), torch.ones(3, 5, dtype=torch.long))
    assert torch.equal(f.log_belief[[0, 2]], g.log_belief[[0, 2]])
    assert torch.isfinite(f.belief).all()


def test_reset_rows_in_place_leaves_other_rows_and_keeps_autograd_out_of_place():
    """Without autograd, reset_rows writes the new rows' encoding into the filter's own; the other rows
    are bit for bit as before, and the new rows equal an encoding of that image batch. With autograd
    on, the encoding is a fresh tensor (a graph may hold the old one)."""
    import tactile_bayes as tb

    f = tb.load_pretrained("tabletop")
    imgs = torch.rand(4, 64, 64, generator=torch.Generator().manual_seed(0))
    new = torch.rand(4, 64, 64, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        f.reset(imgs)
        old = f.image_encoding.features.clone()
        f.reset_rows([1, 3], new)
        feats = f.image_encoding.features
        ref = f.observation_model.encode_image(new[[1, 3]])
        assert torch.equal(feats[[0, 2]], old[[0, 2]])
        assert torch.equal(feats[[1, 3]], ref.features)
        assert torch.equal(f.image_encoding.bias[[1, 3]], ref.bias)
    f.reset(imgs)
    held = f.image_encoding.features
    snapshot = held.clone()
    f.reset_rows([0], new)
    assert torch.equal(held, snapshot)
