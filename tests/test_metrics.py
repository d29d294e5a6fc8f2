import math

import pytest
import torch

from tactile_bayes import metrics


def test_l1_success_nll_entropy_by_hand():
    bel = torch.zeros(2, 3, 3)
    bel[0, 1, 1] = 0.5
    bel[0, 0, 0] = 0.25
    bel[0, 2, 2] = 0.25
    bel[1] = 1 / 9
    true = torch.tensor([[0, 0], [2, 1]])
    est = metrics.map_estimate(bel)
    assert est.tolist() == [[1, 1], [0, 0]]
    assert metrics.l1_error(est, true).tolist() == [2, 3]
    assert metrics.success(est, true, epsilon=2).tolist() == [True, False]
    nll = metrics.nll(bel.log(), true)
    assert nll[0].item() == pytest.approx(math.log(4))
    assert nll[1].item() == pytest.approx(math.log(9))
    ent = metrics.entropy(bel)
    assert ent[0].item() == pytest.approx(-(0.5 * math.log(0.5) + 0.5 * math.log(0.25)))
    assert ent[1].item() == pytest.approx(math.log(9))


def test_nll_is_capped_not_infinite():
    lb = torch.full((1, 2, 2), -math.inf)
    lb[0, 0, 0] = 0
    assert metrics.nll(lb, torch.tensor([[1, 1]])).item() == 50.0


def test_calibration_brute_force_hdr():
    g = torch.Generator().manual_seed(0)
    bel = torch.rand(50, 4, 5, generator=g) ** 3
    bel /= bel.sum(dim=(1, 2), keepdim=True)
    true = torch.stack([torch.randint(0, 4, (50,), generator=g), torch.randint(0, 5, (50,), generator=g)], 1)
    cal = metrics.calibration(bel, true, levels=(0.5, 0.9))
    for i in range(50):
        order = bel[i].flatten().argsort(descending=True)
        for q in (0.5, 0.9):
            region, mass = [], 0.0
            for j in order.tolist():
                if mass >= q:
                    break
                region.append(j)
                mass += bel[i].flatten()[j].item()
            inside = (true[i, 0] * 5 + true[i, 1]).item() in region
            assert cal[q][i].item() == inside


def test_calibrated_sampler_has_nominal_coverage():
    """If the truth is drawn from the belief, the coverage of the level-q region equals the region's mean mass
    (>= q; on a grid the region overshoots q by part of its last cell)."""
    g = torch.Generator().manual_seed(1)
    n = 4000
    bel = torch.softmax(torch.randn(n, 36, generator=g) * 2, dim=1)
    idx = torch.multinomial(bel, 1, generator=g)[:, 0]
    true = torch.stack([idx // 6, idx % 6], 1)
    cal = metrics.calibration(bel.reshape(n, 6, 6), true)
    sorted_p = bel.sort(dim=1, descending=True).values
    before = sorted_p.cumsum(dim=1) - sorted_p  # mass strictly ahead of each cell in the ordering
    for q, inside in cal.items():
        region_mass = (sorted_p * (before < q)).sum(dim=1).mean().item()
        assert region_mass >= q
        # binomial standard error at n = 4000 is < 0.008
        assert abs(inside.float().mean().item() - region_mass) < 0.03


def test_bad_input():
    with pytest.raises(ValueError, match=r"\(B, H, W\)"):
        metrics.nll(torch.zeros(3, 3), torch.tensor([[0, 0]]))
    with pytest.raises(ValueError, match="inside"):
        metrics.nll(torch.zeros(1, 3, 3), torch.tensor([[5, 0]]))
    with pytest.raises(TypeError, match="integer"):
        metrics.nll(torch.zeros(1, 3, 3), torch.tensor([[0.5, 0.0]]))
