"""Random-walk data for training the filter's models: the on-disk format, loading, and torch views.

Format ``tactile-bayes-walks``, version 1
-----------------------------------------
A dataset is a directory::

    meta.json
    shard_00000.npz
    shard_00001.npz
    ...

``meta.json`` is a JSON object with at least::

    {"format": "tactile-bayes-walks", "format_version": 1,
     "scene": "uncluttered",          # preset name (or a description of a user scene)
     "image_size": 64,                # H = W of every depth image
     "tau": 16,                       # samples per finger in one tactile reading
     "transition_noise": 0.0,         # n_t used while recording
     "observation_noise": 0.0,        # sigma of the Gaussian noise already in the recorded readings
     "episodes": 1000}                # number of episodes in all shards once the collection is complete

and any further keys the recorder wants to keep (seed, command line, env kwargs, software versions).

Each shard ``shard_{index:05d}.npz`` (numpy ``.npz``, written by :func:`write_shard`, read with
``allow_pickle=False``) holds ``E`` episodes of ``T`` one-pixel moves each (``E`` may differ between
shards, ``T`` may not):

=========== =============== ======= ==========================================================
key         shape           dtype   meaning
=========== =============== ======= ==========================================================
``depth``   (E, H, W)       float32 the episode's depth image, normalised to [0, 1]
``pixels``  (E, T + 1, 2)   int16   true (row, col) before the first move and after each move
``actions`` (E, T)          int8    commanded direction of each pixel move (0..3 = N, S, E, W)
``moved``   (E, T)          int8    direction the gripper actually moved (differs under n_t)
``tactile`` (E, T, tau, 2)  float32 finger joint-velocity samples recorded during each move
``seeds``   (E,)            int64   the seed each episode was generated from
=========== =============== ======= ==========================================================

Consistency rules checked on load: pixels lie on the ``H x W`` grid; ``pixels[:, t + 1] -
pixels[:, t]`` is the one-pixel displacement of ``moved[:, t]`` (``tactile_bayes.actions.MOVE_DELTAS``)
or zero (a move that would leave the grid stays put); depth and tactile values are finite.

Move ``t`` of an episode is the training sample ``(depth, tactile[t], actions[t]) -> pixels[t + 1]``
for the observation model (the reading is taken while arriving at ``pixels[t + 1]``), and
``(pixels[t], actions[t]) -> pixels[t + 1]`` for the transition model.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tactile_bayes.actions import MOVE_DELTAS, NUM_MOVES
from tactile_bayes.atomic import atomic_write
from tactile_bayes.cli import UserError

FORMAT = "tactile-bayes-walks"
FORMAT_VERSION = 1
META_NAME = "meta.json"
SHARD_PATTERN = re.compile(r"^shard_(\d{5})\.npz$")
REQUIRED_META = ("scene", "image_size", "tau", "transition_noise", "observation_noise", "episodes")

# key -> (numpy kind accepted on read, canonical dtype, number of dimensions)
FIELDS: dict[str, tuple[str, np.dtype, int]] = {
    "depth": ("f", np.dtype(np.float32), 3),
    "pixels": ("iu", np.dtype(np.int16), 3),
    "actions": ("iu", np.dtype(np.int8), 2),
    "moved": ("iu", np.dtype(np.int8), 2),
    "tactile": ("f", np.dtype(np.float32), 4),
    "seeds": ("iu", np.dtype(np.int64), 1),
}


class DatasetError(ValueError, UserError):
    """A walks directory or shard that is missing, truncated, corrupt or inconsistent."""


def shard_name(index: int) -> str:
    return f"shard_{index:05d}.npz"


# -- meta ---------------------------------------------------------------------------------------
def _check_meta(meta: Any, where: str) -> dict:
    if not isinstance(meta, dict):
        raise DatasetError(f"{where}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise DatasetError(
            f"{where}: not a walks dataset (format {meta.get('format')!r}, expected {FORMAT!r})"
        )
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{where}: format_version {meta.get('format_version')!r}, this version reads {FORMAT_VERSION}"
        )
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise DatasetError(f"{where}: missing required keys {missing} (required: {list(REQUIRED_META)})")
    for k in ("image_size", "tau", "episodes"):
        v = meta[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if k == "episodes" else 1):
            raise DatasetError(
                f"{where}: {k!r} must be a {'nonnegative' if k == 'episodes' else 'positive'} "
                f"integer, got {v!r}"
            )
    for k in ("transition_noise", "observation_noise"):
        v = meta[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
            raise DatasetError(f"{where}: {k!r} must be a nonnegative number, got {v!r}")
    return meta


def write_meta(directory, meta: dict) -> Path:
    """Write ``meta.json`` (atomically) after adding ``format``/``format_version`` and validating it."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, **meta}
    _check_meta(meta, "meta")
    blob = json.dumps(meta, indent=2, sort_keys=True).encode()
    path = directory / META_NAME
    atomic_write(path, blob)
    return path


def read_meta(directory) -> dict:
    """The validated ``meta.json`` of a walks directory."""
    directory = Path(directory)
    path = directory / META_NAME
    if not directory.is_dir():
        raise DatasetError(f"{directory}: no such directory (expected a walks dataset with {META_NAME})")
    if not path.is_file():
        raise DatasetError(f"{directory}: no {META_NAME}; is this a tactile-bayes-walks dataset?")
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{path}: not valid JSON ({err}); the file is truncated or corrupt") from err
    return _check_meta(meta, str(path))


# -- shards -------------------------------------------------------------------------------------
def _validate_arrays(
    arrays: dict[str, np.ndarray], where: str, image_size: int | None = None, tau: int | None = None
) -> dict[str, np.ndarray]:
    """Check keys, dtypes kinds, shapes, value ranges and move consistency; return canonical dtypes."""
    missing = [k for k in FIELDS if k not in arrays]
    extra = [k for k in arrays if k not in FIELDS]
    if missing or extra:
        raise DatasetError(f"{where}: expected arrays {list(FIELDS)}; missing {missing}, unexpected {extra}")
    out = {}
    for k, (kinds, dtype, ndim) in FIELDS.items():
        a = np.asarray(arrays[k])
        if a.dtype.kind not in kinds:
            raise DatasetError(
                f"{where}: {k!r} has dtype {a.dtype}, expected {dtype} "
                f"({'floating point' if kinds == 'f' else 'integer'})"
            )
        if a.ndim != ndim:
            raise DatasetError(f"{where}: {k!r} has shape {a.shape}, expected {ndim} dimensions")
        out[k] = a
    e, h, w = out["depth"].shape
    t = out["actions"].shape[1]
    tau_got = out["tactile"].shape[2]
    expected = {
        "depth": (e, h, w),
        "pixels": (e, t + 1, 2),
        "actions": (e, t),
        "moved": (e, t),
        "tactile": (e, t, tau_got, 2),
        "seeds": (e,),
    }
    for k, shp in expected.items():
        if out[k].shape != shp:
            raise DatasetError(
                f"{where}: {k!r} has shape {out[k].shape}, expected {shp} for E={e} episodes of T={t} moves "
                f"(depth (E,H,W), pixels (E,T+1,2), actions/moved (E,T), tactile (E,T,tau,2), seeds (E,))"
            )
    if image_size is not None and (h, w) != (image_size, image_size):
        raise DatasetError(f"{where}: depth images are {h}x{w}, meta.json says image_size={image_size}")
    if tau is not None and tau_got != tau:
        raise DatasetError(f"{where}: tactile readings have tau={tau_got}, meta.json says tau={tau}")
    for k in ("depth", "tactile"):
        bad = ~np.isfinite(out[k])
        if bad.any():
            raise DatasetError(f"{where}: {k!r} has a non-finite value at index {tuple(np.argwhere(bad)[0])}")
    if e and (out["depth"].min() < 0 or out["depth"].max() > 1):
        raise DatasetError(
            f"{where}: 'depth' must be normalised to [0, 1], got range "
            f"[{out['depth'].min()}, {out['depth'].max()}]"
        )
    for k in ("actions", "moved"):
        if out[k].size and (out[k].min() < 0 or out[k].max() >= NUM_MOVES):
            raise DatasetError(
                f"{where}: {k!r} must be in 0..{NUM_MOVES - 1}, got range [{out[k].min()}, {out[k].max()}]"
            )
    px = out["pixels"].astype(np.int64)
    if px.size and (px.min() < 0 or px[..., 0].max() >= h or px[..., 1].max() >= w):
        raise DatasetError(
            f"{where}: 'pixels' must lie on the {h}x{w} grid, got rows "
            f"[{px[..., 0].min()}, {px[..., 0].max()}], cols [{px[..., 1].min()}, {px[..., 1].max()}]"
        )
    if t:
        step = px[:, 1:] - px[:, :-1]  # (E, T, 2)
        want = np.asarray(MOVE_DELTAS, dtype=np.int64)[out["moved"].astype(np.int64)]
        ok = (step == want).all(-1) | (step == 0).all(-1)
        if not ok.all():
            ei, ti = np.argwhere(~ok)[0]
            raise DatasetError(
                f"{where}: episode {ei} move {ti}: pixel {px[ei, ti].tolist()} -> {px[ei, ti + 1].tolist()} is "
                f"not the one-pixel move of moved={int(out['moved'][ei, ti])} (nor a stay at the border)"
            )
    return {k: v.astype(FIELDS[k][1], copy=False) for k, v in out.items()}


def write_shard(directory, index: int, arrays: dict[str, np.ndarray]) -> Path:
    """Validate ``arrays`` (see the module docstring), cast them to the canonical dtypes and write
    ``shard_{index:05d}.npz`` atomically (a temporary file, then ``os.replace``). Returns its path.

    Integer inputs are range-checked before the narrowing casts, so nothing wraps around silently.
    """
    if isinstance(index, bool) or not isinstance(index, int | np.integer) or not 0 <= index < 100_000:
        raise ValueError(f"index: expected an integer in 0..99999, got {index!r}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for k in ("pixels", "actions", "moved"):  # before the cast to int8/int16 can wrap
        a = np.asarray(arrays.get(k, np.zeros(0, np.int64)))
        info = np.iinfo(FIELDS[k][1])
        if a.dtype.kind in "iu" and a.size and (a.min() < info.min or a.max() > info.max):
            raise DatasetError(f"{k!r}: values [{a.min()}, {a.max()}] do not fit {FIELDS[k][1]}")
    canon = _validate_arrays(dict(arrays), f"shard {index}")
    path = directory / shard_name(int(index))
    atomic_write(path, lambda fh: np.savez_compressed(fh, **canon))
    return path


def read_shard(path, image_size: int | None = None, tau: int | None = None) -> dict[str, np.ndarray]:
    """Load and validate one shard (``allow_pickle=False``)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such shard file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as err:  # zipfile, zlib, numpy's header parser and pickle refusal each raise their own
        raise DatasetError(
            f"{path}: cannot read the shard ({type(err).__name__}: {err}); it is truncated, corrupt or "
            "holds pickled objects"
        ) from err
    return _validate_arrays(arrays, str(path), image_size, tau)


def shard_paths(directory) -> list[Path]:
    """Shards of a walks directory in index order; the indices must be 0, 1, 2, ... without gaps."""
    directory = Path(directory)
    found = sorted((int(m.group(1)), p) for p in directory.iterdir() if (m := SHARD_PATTERN.match(p.name)))
    for expect, (idx, _) in enumerate(found):
        if idx != expect:
            raise DatasetError(
                f"{directory}: shard {shard_name(expect)} is missing (found {shard_name(idx)})"
            )
    return [p for _, p in found]


# -- loaded data ----------------------------------------------------------------------------------
@dataclass
class Walks:
    """All episodes of a walks directory, concatenated (arrays as in the module docstring)."""

    meta: dict
    depth: np.ndarray  # (E, H, W) float32
    pixels: np.ndarray  # (E, T + 1, 2) int16
    actions: np.ndarray  # (E, T) int8
    moved: np.ndarray  # (E, T) int8
    tactile: np.ndarray  # (E, T, tau, 2) float32
    seeds: np.ndarray  # (E,) int64
    shard_of: np.ndarray = field(default=None)  # (E,) int, which shard each episode came from

    @property
    def num_episodes(self) -> int:
        return self.depth.shape[0]

    @property
    def moves_per_episode(self) -> int:
        return self.actions.shape[1]

    @property
    def image_size(self) -> int:
        return self.depth.shape[1]

    @property
    def tau(self) -> int:
        return self.tactile.shape[2]


def load_walks(directory, *, require_complete: bool = True) -> Walks:
    """Read ``meta.json`` and every shard of ``directory`` into one :class:`Walks`.

    Args:
        require_complete: raise unless the shards hold exactly ``meta["episodes"]`` episodes; pass False
            to train on a collection that was interrupted (the shards present must still be contiguous).
    """
    directory = Path(directory)
    meta = read_meta(directory)
    paths = shard_paths(directory)
    if not paths:
        raise DatasetError(f"{directory}: no shards ({shard_name(0)}, ...) found")
    parts = [read_shard(p, meta["image_size"], meta["tau"]) for p in paths]
    lengths = {p.name: a["actions"].shape[1] for p, a in zip(paths, parts, strict=True)}
    if len(set(lengths.values())) > 1:
        raise DatasetError(
            f"{directory}: shards hold episodes of different lengths (moves per episode: {lengths})"
        )
    walks = Walks(
        meta=meta,
        **{k: np.concatenate([a[k] for a in parts]) for k in FIELDS},
        shard_of=np.concatenate([np.full(a["seeds"].shape[0], i) for i, a in enumerate(parts)]),
    )
    if require_complete and walks.num_episodes != meta["episodes"]:
        raise DatasetError(
            f"{directory}: shards hold {walks.num_episodes} episodes, meta.json says {meta['episodes']} "
            "(an interrupted collection? resume it, or load with require_complete=False)"
        )
    return walks


def scene_keys(walks: Walks) -> np.ndarray:
    """``(E,)`` int: episodes with byte-identical depth images share a key (the same scene)."""
    digests = [hashlib.sha1(np.ascontiguousarray(d).tobytes()).digest() for d in walks.depth]
    index: dict[bytes, int] = {}
    return np.asarray([index.setdefault(d, len(index)) for d in digests], dtype=np.int64)


def split_episodes(walks: Walks, val_fraction: float = 0.1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation episode indices, with whole scenes held out.

    Episodes are grouped by scene (identical depth image, :func:`scene_keys`), so no validation scene is
    ever seen in training even if a recorder walked one scene several times. ``ceil(val_fraction *
    scenes)`` scenes (at least 1, at most all but 1) go to validation, drawn with ``seed``.
    """
    if not 0.0 < val_fraction < 1.0:
        raise ValueError(f"val_fraction: expected a fraction in (0, 1), got {val_fraction}")
    keys = scene_keys(walks)
    n_scenes = int(keys.max()) + 1 if keys.size else 0
    if n_scenes < 2:
        raise DatasetError(f"cannot hold out scenes: the data has {n_scenes} distinct scene(s), need >= 2")
    n_val = min(max(int(np.ceil(val_fraction * n_scenes)), 1), n_scenes - 1)
    perm = np.random.default_rng(seed).permutation(n_scenes)
    val_scene = np.zeros(n_scenes, dtype=bool)
    val_scene[perm[:n_val]] = True
    is_val = val_scene[keys]
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


class MoveDataset(torch.utils.data.Dataset):
    """Per-move samples of some episodes of a :class:`Walks`; the depth images are not copied per sample.

    Sample ``i`` is a dict with ``episode`` (index into :attr:`depth`), ``move`` (t), ``tactile``
    ``(tau, 2)`` float32, ``action`` long (commanded), ``pixel`` ``(2,)`` long before the move and
    ``next_pixel`` ``(2,)`` long after it. The tensors share memory with the loaded arrays.

    :meth:`grouped_batches` yields batches that group several moves of each episode, so an observation
    model encodes each image once per batch.
    """

    def __init__(self, walks: Walks, episodes=None):
        self.walks = walks
        eps = np.arange(walks.num_episodes) if episodes is None else np.asarray(episodes, dtype=np.int64)
        if eps.ndim != 1 or (eps.size and (eps.min() < 0 or eps.max() >= walks.num_episodes)):
            raise ValueError(f"episodes: expected indices in 0..{walks.num_episodes - 1}, got {eps!r}")
        self.episodes = eps
        self.depth = torch.from_numpy(walks.depth)  # (E_all, H, W), shared
        self.tactile = torch.from_numpy(walks.tactile)  # (E_all, T, tau, 2), shared
        self.actions = torch.from_numpy(walks.actions.astype(np.int64))
        self.pixels = torch.from_numpy(walks.pixels.astype(np.int64))
        self.moves = walks.moves_per_episode

    def __len__(self) -> int:
        return self.episodes.size * self.moves

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        i %= len(self)
        e, t = int(self.episodes[i // self.moves]), i % self.moves
        return {
            "episode": e,
            "move": t,
            "tactile": self.tactile[e, t],
            "action": self.actions[e, t],
            "pixel": self.pixels[e, t],
            "next_pixel": self.pixels[e, t + 1],
        }

    def batch(self, episodes: torch.Tensor, moves: torch.Tensor) -> dict[str, torch.Tensor]:
        """Gather ``moves`` ``(G, M)`` of ``episodes`` ``(G,)`` (indices into the loaded walks): ``depth``
        ``(G, H, W)``, ``tactile`` ``(G, M, tau, 2)``, ``action`` ``(G, M)``, ``pixel`` and ``next_pixel``
        ``(G, M, 2)``."""
        e = episodes[:, None]
        return {
            "depth": self.depth[episodes],
            "tactile": self.tactile[e, moves],
            "action": self.actions[e, moves],
            "pixel": self.pixels[e, moves],
            "next_pixel": self.pixels[e, moves + 1],
        }

    def plan(
        self,
        groups_per_batch: int,
        moves_per_group: int,
        generator: torch.Generator | None = None,
        shuffle: bool = True,
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """One epoch as a list of ``(episodes (G,), moves (G, M))`` batches.

        Each episode's moves are permuted and cut into ``T // M`` chunks of ``M`` (the ``T mod M`` left
        over are dropped this epoch: different ones each epoch when shuffling); round ``r`` takes chunk
        ``r`` of every episode in a fresh episode order, ``G`` episodes per batch, so an episode never
        appears twice in a batch and every kept move is visited once. Without ``shuffle`` the order is
        sequential (for validation) and ``M`` is capped at ``T``.
        """
        m = min(moves_per_group, self.moves)
        if groups_per_batch < 1 or m < 1:
            raise ValueError(
                f"groups_per_batch and moves_per_group must be >= 1, got {groups_per_batch}, {m}"
            )
        n_ep = self.episodes.size
        eps = torch.from_numpy(self.episodes)
        if shuffle:
            # an independent uniform permutation of each episode's moves, in one call
            order = torch.rand(n_ep, self.moves, generator=generator).argsort(dim=1)
        else:
            order = torch.arange(self.moves).expand(n_ep, -1)
        chunks = self.moves // m
        batches = []
        for r in range(chunks):
            ep_order = torch.randperm(n_ep, generator=generator) if shuffle else torch.arange(n_ep)
            for s in range(0, n_ep, groups_per_batch):
                sel = ep_order[s : s + groups_per_batch]
                batches.append((eps[sel], order[sel, r * m : (r + 1) * m]))
        if not shuffle and self.moves % m:  # validation sees every move: one last shorter chunk
            for s in range(0, n_ep, groups_per_batch):
                batches.append((eps[s : s + groups_per_batch], order[s : s + groups_per_batch, chunks * m :]))
        return batches

    def grouped_batches(
        self,
        groups_per_batch: int,
        moves_per_group: int,
        generator: torch.Generator | None = None,
        shuffle: bool = True,
    ) -> Iterator[dict[str, torch.Tensor]]:
        """Iterate the batches of :meth:`plan` as gathered dicts (see :meth:`batch`)."""
        for episodes, moves in self.plan(groups_per_batch, moves_per_group, generator, shuffle):
            yield self.batch(episodes, moves)
