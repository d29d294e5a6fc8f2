"""The walks data format (analysis.dataset) and filter training (analysis.train_filter) on synthetic walks.

The synthetic data is learnable by construction: every reading is a deterministic function of the depth
image around the pixel (the depth where the move arrives, and its difference to where it left), so a
model conditioned on the image can localise a move far better than the uniform ``log(H W)``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
import tyro
from safetensors.torch import load_file

from analysis.dataset import (
    DatasetError,
    MoveDataset,
    load_walks,
    read_meta,
    read_shard,
    scene_keys,
    split_episodes,
    write_meta,
    write_shard,
)
from analysis.train_filter import Args, CheckpointError, load_checkpoint, main
from tactile_bayes import HistogramFilter
from tactile_bayes.actions import MOVE_DELTAS
from tactile_bayes.atomic import atomic_write
from tactile_bayes.models import FactorizedObservationModel, UNetObservationModel

SIZE, TAU = 16, 4


def synthetic_episodes(n: int, moves: int, seed: int, transition_noise: float = 0.0) -> dict[str, np.ndarray]:
    """``n`` random walks on random box scenes; readings = f(depth at the new pixel, depth difference)."""
    rng = np.random.default_rng(seed)
    deltas = np.asarray(MOVE_DELTAS)
    out = {
        "depth": np.zeros((n, SIZE, SIZE), np.float32),
        "pixels": np.zeros((n, moves + 1, 2), np.int64),
        "actions": np.zeros((n, moves), np.int64),
        "moved": np.zeros((n, moves), np.int64),
        "tactile": np.zeros((n, moves, TAU, 2), np.float32),
        "seeds": seed * 1000 + np.arange(n),
    }
    ramp = np.linspace(0.0, 1.0, TAU)
    for j in range(n):
        img = 0.3 * rng.uniform() * np.linspace(0, 1, SIZE)[None, :].repeat(SIZE, 0)
        for _ in range(4):
            r, c = rng.integers(0, SIZE - 3, 2)
            h, w = rng.integers(2, 6, 2)
            img[r : r + h, c : c + w] = rng.uniform(0.2, 1.0)
        depth = np.clip(img, 0, 1)
        out["depth"][j] = depth
        p = rng.integers(0, SIZE, 2)
        out["pixels"][j, 0] = p
        for t in range(moves):
            valid = [a for a in range(4) if (0 <= p + deltas[a]).all() and (p + deltas[a] < SIZE).all()]
            a = int(rng.choice(valid))
            b = int(rng.integers(0, 4)) if rng.uniform() < transition_noise else a
            q = p + deltas[b]
            if not ((0 <= q).all() and (q < SIZE).all()):
                q = p  # a move off the grid stays put
            out["actions"][j, t], out["moved"][j, t] = a, b
            out["tactile"][j, t, :, 0] = 3.0 * depth[q[0], q[1]]
            out["tactile"][j, t, :, 1] = 3.0 * (depth[q[0], q[1]] - depth[p[0], p[1]]) * ramp
            p = q
            out["pixels"][j, t + 1] = p
    return out


def write_synthetic(
    directory: Path,
    episodes: int = 80,
    moves: int = 32,
    shards: int = 2,
    seed: int = 0,
    transition_noise: float = 0.1,
) -> dict[str, np.ndarray]:
    data = synthetic_episodes(episodes, moves, seed, transition_noise)
    for i, idx in enumerate(np.array_split(np.arange(episodes), shards)):
        write_shard(directory, i, {k: v[idx] for k, v in data.items()})
    write_meta(
        directory,
        {
            "scene": "synthetic",
            "image_size": SIZE,
            "tau": TAU,
            "transition_noise": transition_noise,
            "observation_noise": 0.0,
            "episodes": episodes,
        },
    )
    return data


@pytest.fixture(scope="module")
def walks_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("walks")
    write_synthetic(d)
    return d


def tiny_args(data: Path, out: Path, **kw) -> Args:
    base = dict(
        data=data,
        out=out,
        model="factorized",
        epochs=4,
        lr=1e-2,
        transition_lr=5e-2,
        groups_per_batch=4,
        moves_per_group=8,
        depth=2,
        base_channels=8,
        feature_dim=8,
        obs_dim=8,
        hidden=32,
        warmup_steps=5,
        val_fraction=0.2,
        progress=False,
        checkpoint_every=7,
    )
    return Args(**{**base, **kw})


# -- the data format -----------------------------------------------------------------------------
def test_write_read_round_trip(tmp_path):
    data = write_synthetic(tmp_path, episodes=6, moves=5, shards=3)
    walks = load_walks(tmp_path)
    assert (
        walks.num_episodes == 6
        and walks.moves_per_episode == 5
        and walks.image_size == SIZE
        and walks.tau == TAU
    )
    for k, dtype in (
        ("depth", np.float32),
        ("pixels", np.int16),
        ("actions", np.int8),
        ("moved", np.int8),
        ("tactile", np.float32),
        ("seeds", np.int64),
    ):
        got = getattr(walks, k)
        assert got.dtype == dtype, k
        np.testing.assert_array_equal(got, data[k].astype(dtype))
    assert walks.shard_of.tolist() == [0, 0, 1, 1, 2, 2]
    meta = read_meta(tmp_path)
    assert meta["format"] == "tactile-bayes-walks" and meta["format_version"] == 1 and meta["episodes"] == 6
    assert not list(tmp_path.glob(".*tmp")), "temporary files left behind"
    with np.load(tmp_path / "shard_00000.npz", allow_pickle=False) as npz:
        assert sorted(npz.files) == sorted(["depth", "pixels", "actions", "moved", "tactile", "seeds"])


def test_atomic_write_leaves_old_file_on_a_crash(tmp_path):
    target = tmp_path / "f.bin"
    target.write_bytes(b"old")

    def crash(fh):
        fh.write(b"half of the new")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, crash)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def _one_shard(tmp_path, **changes) -> dict:
    data = synthetic_episodes(3, 4, seed=1)
    data.update(changes)
    return data


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda d: d.pop("moved"), "missing"),
        (lambda d: d.update(actions=d["actions"].astype(np.float32)), "integer"),
        (lambda d: d.update(tactile=d["tactile"][:, :, :, :1]), "shape"),
        (lambda d: d.update(seeds=d["seeds"][:2]), "shape"),
        (lambda d: d["tactile"].__setitem__((1, 2, 0, 0), np.nan), "non-finite"),
        (lambda d: d["depth"].__setitem__((0, 0, 0), 1.5), r"\[0, 1\]"),
        (lambda d: d["actions"].__setitem__((0, 0), 4), "0..3"),
        (lambda d: d["pixels"].__setitem__((2, 4, 1), SIZE), "grid"),
        (
            lambda d: d["pixels"].__setitem__(
                (0, 40 // 10, 0), d["pixels"][0, 4, 0] + (2 if d["pixels"][0, 4, 0] < 8 else -2)
            ),
            "episode 0 move 3",
        ),
        (lambda d: d["pixels"].__setitem__((0, 0, 0), 40000), "int16"),
    ],
)
def test_bad_arrays_are_refused_on_write(tmp_path, change, match):
    data = synthetic_episodes(3, 4, seed=1)
    change(data)
    with pytest.raises(DatasetError, match=match):
        write_shard(tmp_path, 0, data)
    assert not (tmp_path / "shard_00000.npz").exists()


def test_corrupt_or_missing_files_give_clear_errors(tmp_path):
    with pytest.raises(DatasetError, match="no such directory"):
        load_walks(tmp_path / "nowhere")
    with pytest.raises(DatasetError, match="meta.json"):
        load_walks(tmp_path)
    write_synthetic(tmp_path, episodes=6, moves=4, shards=3)
    shard = tmp_path / "shard_00001.npz"
    good = shard.read_bytes()

    shard.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(DatasetError, match="shard_00001.npz.*truncated"):
        load_walks(tmp_path)
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF  # one corrupted byte inside the compressed arrays
    shard.write_bytes(bytes(flipped))
    with pytest.raises(DatasetError, match="shard_00001.npz"):
        read_shard(shard)
    shard.write_bytes(b"\x00" * 100)  # garbage
    with pytest.raises(DatasetError, match="cannot read"):
        read_shard(shard)
    arrays = dict(np.load(tmp_path / "shard_00000.npz"))  # a pickled object array: refused, never unpickled
    arrays["seeds"] = np.array([{"evil": 1}, 2], dtype=object)
    with zipfile.ZipFile(shard, "w") as zf:
        for k, v in arrays.items():
            with zf.open(f"{k}.npy", "w") as fh:
                np.lib.format.write_array(fh, v, allow_pickle=True)
    with pytest.raises(DatasetError, match="pickled"):
        read_shard(shard)
    shard.write_bytes(good)
    assert load_walks(tmp_path).num_episodes == 6

    (tmp_path / "shard_00001.npz").rename(tmp_path / "shard_00003.npz")  # a gap in the indices
    with pytest.raises(DatasetError, match="shard_00001.npz is missing"):
        load_walks(tmp_path)
    (tmp_path / "shard_00003.npz").unlink()
    (tmp_path / "shard_00002.npz").unlink()  # shard 0 alone: a collection stopped after its first shard
    with pytest.raises(DatasetError, match="interrupted"):
        load_walks(tmp_path)
    assert load_walks(tmp_path, require_complete=False).num_episodes == 2

    meta = json.loads((tmp_path / "meta.json").read_text())
    (tmp_path / "meta.json").write_text(json.dumps({**meta, "tau": TAU + 1}))
    with pytest.raises(DatasetError, match="tau"):
        load_walks(tmp_path, require_complete=False)
    (tmp_path / "meta.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "scene"}))
    with pytest.raises(DatasetError, match="missing required keys"):
        read_meta(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({**meta, "format": "something-else"}))
    with pytest.raises(DatasetError, match="not a walks dataset"):
        read_meta(tmp_path)
    (tmp_path / "meta.json").write_text('{"format": "tactile-bayes-wa')
    with pytest.raises(DatasetError, match="not valid JSON"):
        read_meta(tmp_path)


def test_different_episode_lengths_are_refused(tmp_path):
    write_shard(tmp_path, 0, synthetic_episodes(2, 4, seed=0))
    write_shard(tmp_path, 1, synthetic_episodes(2, 5, seed=1))
    write_meta(
        tmp_path,
        {
            "scene": "s",
            "image_size": SIZE,
            "tau": TAU,
            "transition_noise": 0.0,
            "observation_noise": 0.0,
            "episodes": 4,
        },
    )
    with pytest.raises(DatasetError, match="different lengths"):
        load_walks(tmp_path)


def test_split_holds_out_whole_scenes(tmp_path):
    data = synthetic_episodes(10, 3, seed=2)
    data = {k: np.concatenate([v, v[:4]]) for k, v in data.items()}  # episodes 10..13 revisit scenes 0..3
    write_shard(tmp_path, 0, data)
    write_meta(
        tmp_path,
        {
            "scene": "s",
            "image_size": SIZE,
            "tau": TAU,
            "transition_noise": 0.0,
            "observation_noise": 0.0,
            "episodes": 14,
        },
    )
    walks = load_walks(tmp_path)
    keys = scene_keys(walks)
    assert keys.max() == 9 and (keys[10:] == keys[:4]).all()
    train, val = split_episodes(walks, 0.3, seed=0)
    assert sorted(np.concatenate([train, val]).tolist()) == list(range(14))
    assert not set(keys[train]) & set(keys[val]), "a validation scene was seen in training"
    assert len(set(keys[val])) == 3
    again = split_episodes(walks, 0.3, seed=0)
    assert all((x == y).all() for x, y in zip((train, val), again, strict=True))


def test_move_dataset_samples_and_batches(walks_dir):
    walks = load_walks(walks_dir)
    eps = np.array([3, 7, 11])
    ds = MoveDataset(walks, eps)
    assert len(ds) == 3 * walks.moves_per_episode
    s = ds[walks.moves_per_episode + 5]  # episode 7, move 5
    assert s["episode"] == 7 and s["move"] == 5
    assert torch.equal(s["tactile"], torch.from_numpy(walks.tactile[7, 5]))
    assert s["action"] == walks.actions[7, 5]
    assert (
        s["pixel"].tolist() == walks.pixels[7, 5].tolist()
        and s["next_pixel"].tolist() == walks.pixels[7, 6].tolist()
    )
    # no per-sample copies: the samples are views of the loaded arrays
    assert np.shares_memory(s["tactile"].numpy(), walks.tactile)
    assert np.shares_memory(ds.depth.numpy(), walks.depth)

    g = torch.Generator().manual_seed(0)
    plan = ds.plan(groups_per_batch=2, moves_per_group=10, generator=g)
    seen = set()
    for episodes, moves in plan:
        assert len(set(episodes.tolist())) == len(episodes), "an episode twice in one batch"
        for e, ms in zip(episodes.tolist(), moves.tolist(), strict=True):
            for t in ms:
                assert (e, t) not in seen
                seen.add((e, t))
    assert len(seen) == 3 * (walks.moves_per_episode // 10) * 10  # T mod M moves dropped per episode
    batch = ds.batch(*plan[0])
    assert batch["depth"].shape == (2, SIZE, SIZE) and batch["tactile"].shape == (2, 10, TAU, 2)
    val_plan = ds.plan(2, 10, shuffle=False)
    assert sum(m.numel() for _, m in val_plan) == len(ds)


# -- training -----------------------------------------------------------------------------------
def test_cli_parses_the_documented_command():
    args = tyro.cli(
        Args,
        args=[
            "--model",
            "unet",
            "--data",
            "walks",
            "--out",
            "run",
            "--obs-noise",
            "0.05",
            "--max-minutes",
            "30",
        ],
    )
    assert (
        args.model == "unet"
        and args.data == Path("walks")
        and args.obs_noise == 0.05
        and args.max_minutes == 30
    )


def test_factorized_training_beats_uniform(walks_dir, tmp_path):
    summary = main(tiny_args(walks_dir, tmp_path))
    uniform = math.log(SIZE * SIZE)
    assert summary["uniform_nll"] == pytest.approx(uniform)
    assert summary["completed"] and summary["epochs"] == 4
    first, best = summary["history"][0]["nll"], summary["val"]["nll"]
    assert best < uniform - 0.3, summary["history"]
    assert best < first
    # not asserted: top1 / within1. After 4 tiny epochs they sit within 1-2 s.e. of chance on the 512
    # held-out moves (within1 0.025 with 1 torch thread, 0.045 with 2, on one AMD EPYC; chance 5 / 256 =
    # 0.020), so they flip with the CPU's rounding; the held-out NLL above is the learning claim
    # f_T learned the recorded motion: better than its initial guess, on held-out moves
    trans = [h["transition_nll"] for h in summary["history"]]
    assert trans[-1] < trans[0]

    on_disk = json.loads((tmp_path / "train_summary.json").read_text())
    assert on_disk["val"] == summary["val"] and on_disk["data"]["episodes"] == 80
    assert (
        on_disk["hardware"]["torch_threads"] == torch.get_num_threads() and "platform" in on_disk["hardware"]
    )
    assert on_disk["data"]["val_episodes"] + on_disk["data"]["train_episodes"] == 80
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))

    filt = HistogramFilter.from_pretrained(tmp_path / "filter")
    assert isinstance(filt.observation_model, FactorizedObservationModel)
    assert filt.observation_model.obs_scale != 1.0  # set from the data's RMS reading
    walks = load_walks(walks_dir)
    with torch.inference_mode():
        filt.reset(torch.from_numpy(walks.depth[:2]), prior=None)
        for t in range(walks.moves_per_episode):
            filt.step(torch.from_numpy(walks.tactile[:2, t]), torch.from_numpy(walks.actions[:2, t]).long())
    assert torch.isfinite(filt.log_belief[filt.log_belief > -math.inf]).all()
    truth = torch.from_numpy(walks.pixels[:2, -1]).long()
    log_p_true = filt.log_belief[torch.arange(2), truth[:, 0], truth[:, 1]]
    assert (log_p_true > -uniform).all(), (
        "after a whole walk the true pixel is likelier than under the uniform prior"
    )


def test_unet_training_runs_and_writes_a_loadable_filter(walks_dir, tmp_path):
    summary = main(tiny_args(walks_dir, tmp_path, model="unet", epochs=1, lr=3e-3, obs_noise=0.1))
    assert summary["completed"] and math.isfinite(summary["val"]["nll"])
    filt = HistogramFilter.from_pretrained(tmp_path / "filter")
    assert isinstance(filt.observation_model, UNetObservationModel)
    assert filt.observation_model.config == summary["model"]["config"]


def test_resume_reproduces_an_uninterrupted_run(walks_dir, tmp_path):
    args = tiny_args(walks_dir, tmp_path / "straight", epochs=2, obs_noise=0.2)
    straight = main(args)
    cut = dataclasses.replace(
        args, out=tmp_path / "cut", stop_after_steps=5
    )  # mid-epoch, off the checkpoint grid
    first = main(cut)
    assert first["stopped"] == "stop_after_steps" and first["steps"] == 5 and not first["completed"]
    assert (tmp_path / "cut" / "filter" / "config.json").is_file()  # a usable filter even when stopped early
    with pytest.raises(FileExistsError, match="--resume"):
        main(cut)
    with pytest.raises(CheckpointError, match="different arguments"):
        main(dataclasses.replace(cut, resume=True, lr=2e-2))
    resumed = main(dataclasses.replace(cut, stop_after_steps=None, resume=True))
    assert resumed["completed"] and resumed["steps"] == straight["steps"]

    a, state_a = load_checkpoint(tmp_path / "straight")
    b, state_b = load_checkpoint(tmp_path / "cut")
    assert sorted(a) == sorted(b)
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert state_a["history"] == state_b["history"] and state_a["best"] == state_b["best"]
    fa = load_file(tmp_path / "straight" / "filter" / "model.safetensors")
    fb = load_file(tmp_path / "cut" / "filter" / "model.safetensors")
    assert all(torch.equal(fa[k], fb[k]) for k in fa)
    assert len(list((tmp_path / "cut").glob("checkpoint-*.safetensors"))) == 1


def test_corrupt_checkpoint_is_refused(walks_dir, tmp_path):
    main(tiny_args(walks_dir, tmp_path, epochs=1, stop_after_steps=2))
    state = json.loads((tmp_path / "checkpoint.json").read_text())
    weights = tmp_path / state["weights"]
    weights.write_bytes(weights.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match="checksum"):
        main(tiny_args(walks_dir, tmp_path, epochs=1, resume=True))
    (tmp_path / "checkpoint.json").write_text("{")
    with pytest.raises(CheckpointError, match="JSON"):
        load_checkpoint(tmp_path)
