"""Inputs that used to give silent wrong answers or unhelpful errors: NaN beliefs in the metrics, a depth
noise that blanks the image, user scenes and meshes (names, cache directory, progress, empty views)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch
import trimesh

import envs
from analysis import build_meshes
from envs import meshes as M
from envs.depth_noise import DepthNoise, check_depth_noise
from envs.scene import VIEW_SIZE, MeshObject, Primitive, Scene
from tactile_bayes import metrics


# -- metrics ----------------------------------------------------------------------------------------------
def test_summarise_refuses_a_nan_belief():
    belief = torch.full((2, 4, 4), 1 / 16)
    belief[1, 2, 3] = float("nan")
    truth = torch.tensor([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match=r"belief: NaN in filter\(s\) \[1\]"):
        metrics.summarise(belief, belief.log(), truth)
    good = torch.full((2, 4, 4), 1 / 16)
    with pytest.raises(ValueError, match=r"log_belief: NaN in filter\(s\) \[1\]"):
        metrics.summarise(good, belief.log(), truth)
    out = metrics.summarise(good, good.log(), truth)
    assert out["nll"] == pytest.approx(math.log(16)) and out["entropy"] == pytest.approx(math.log(16))


def test_metrics_still_accept_minus_inf_log_beliefs():
    lb = torch.full((1, 2, 2), -math.inf)
    lb[0, 1, 1] = 0.0
    assert metrics.nll(lb, torch.tensor([[1, 1]])).item() == 0.0
    assert metrics.nll(lb, torch.tensor([[0, 0]])).item() == 50.0


# -- depth noise --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [100, 10, 10.5, {"missing_prob": 1.0}, {"outlier_prob": 1.0}, {"sigma": 0.05}])
def test_a_depth_noise_that_makes_the_image_meaningless_is_refused(value):
    with pytest.raises(ValueError, match="meaningless"):
        check_depth_noise(value)


def test_the_environment_refuses_a_blanking_depth_noise_and_keeps_a_strong_one():
    with pytest.raises(ValueError, match="meaningless"):
        envs.TactileLocalizationEnv(scene="uncluttered", depth_noise=100)
    assert DepthNoise().max_scale() == pytest.approx(10.0)
    obs, _ = envs.TactileLocalizationEnv(scene="uncluttered", depth_noise=5).reset(seed=0)
    depth = np.asarray(obs["depth"])
    assert depth.std() > 0.01, "a 5x noisier sensor still shows the objects"


# -- scenes and meshes ------------------------------------------------------------------------------------------
def test_an_unknown_mesh_name_lists_the_shipped_ones():
    with pytest.raises(FileNotFoundError) as err:
        MeshObject("teapot", position=(0.0, 0.0))
    msg = str(err.value)
    assert "teapot" in msg and all(name in msg for name in M.MESH_NAMES)


def _small_box():
    return trimesh.creation.box((0.04, 0.03, 0.02))


def test_an_unwritable_cache_names_the_setting_that_moves_it(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")

    def no_coacd(*a, **kw):
        raise AssertionError("decomposed although the result could not be cached")

    monkeypatch.setattr(M, "decompose", no_coacd)
    monkeypatch.setenv(M.CACHE_ENV, str(blocker / "cache"))
    with pytest.raises(M.CacheDirError, match="TACTILE_BAYES_CACHE"):
        M.user_mesh_asset(_small_box())
    with pytest.raises(M.CacheDirError, match="cache="):
        M.user_mesh_asset(_small_box(), cache=blocker / "cache")


def test_a_first_decomposition_shows_progress_and_the_cache_can_be_cleared(tmp_path, capsys):
    first = M.user_mesh_asset(_small_box(), name="box", cache=tmp_path)
    err = capsys.readouterr().err
    assert "decomposing mesh 'box'" in err and str(tmp_path / "meshes") in err
    cached = list((tmp_path / "meshes").glob("user_*.npz"))
    assert len(cached) == 1
    again = M.user_mesh_asset(_small_box(), name="box", cache=tmp_path)
    assert "decomposing" not in capsys.readouterr().err and len(again.parts) == len(first.parts)
    M.user_mesh_asset(_small_box(), name="quiet", cache=tmp_path, threshold=0.5, progress=False)
    assert capsys.readouterr().err == ""
    present = sorted((tmp_path / "meshes").glob("user_*.npz"))
    assert len(present) == 2 and sorted(M.clear_cache(tmp_path)) == present
    assert not list((tmp_path / "meshes").glob("user_*.npz"))


def test_the_clear_cache_command_empties_the_cache(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(M.CACHE_ENV, str(tmp_path))
    M.user_mesh_asset(_small_box(), progress=False)
    assert build_meshes.main(["--clear-cache"]) == 0
    assert "removed 1 cached decomposition" in capsys.readouterr().out
    assert not list((tmp_path / "meshes").glob("*.npz"))


def test_a_scene_outside_the_camera_view_is_refused_and_a_partly_hidden_one_warned():
    half = VIEW_SIZE / 2
    away = Primitive("box", (0.02, 0.02, 0.02), (half + 0.05, 0.0))
    with pytest.raises(ValueError, match="outside the camera's view"):
        Scene([away])
    with pytest.warns(UserWarning, match=r"objects\[1\] lie outside"):
        Scene([Primitive("box", (0.02, 0.02, 0.02), (0.0, 0.0)), away])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Scene([Primitive("box", (0.02, 0.02, 0.02), (half - 0.01, 0.0))])  # partly in view: fine
