"""An oracle observation model: expected tactile readings measured in the simulator on the episode's own scene.

:class:`SimulatedObservationModel` is an *upper reference*, not a deployable filter. It needs the
simulator and the exact scene (object poses, shapes), which a robot never has; a model conditioned on
the depth image alone can at best approach it. ``analysis.filter_eval`` runs it as ``oracle``;
``analysis.oracle`` fits its noise model and scores the filter with it on recorded walks.

**Expected readings.** For every scene ``b``, direction ``a`` and pixel ``(r, c)``, ``E[b, a, r, c]``
``(tau, 2)`` is the reading (both fingers' joint velocities, rad/s) recorded while the hand *arrives* at
``(r, c)`` by a one-pixel move in direction ``a``, measured by a straight sweep: for EAST, every row is
swept from :data:`SWEEP_LEAD_IN` + 1 pixels off the image's west edge to its east edge one pixel move at
a time, exactly as the environment moves the hand (same model, same mocap path with its velocity
feed-forward, same substeps and sampling, same saturation at ``TACTILE_LIMIT``); NORTH, SOUTH and WEST
likewise along columns / rows. All lines of all scenes are parallel ``mujoco.rollout`` rollouts
(:class:`envs.sim.Stepper`), in chunks that bound the state buffer. The lead-in lets the fingers start
at rest in free space, as a walk's start pixel does.

**Sweep cost.** One scene is ``4 * N`` lines of ``N + SWEEP_LEAD_IN`` moves of
``substeps_per_move(tau)`` physics steps: for ``N = 64``, ``tau = 16``, 256 lines x 68 moves x 16 steps =
279 k physics steps, all in one batched rollout per chunk (mesh scenes cost more per step). The time of
the last build is in :attr:`SimulatedObservationModel.sweep_seconds`.

**Likelihood.** A random walk's reading at its true pixel differs from the straight sweep's there: the
fingers' state depends on the path. A finger dragged over an object trails behind the hand (it is 15.5
cm long: 20 degrees of deflection put its tip 5 px back) and rings for a while after snapping off an
edge, so the sweep's readings at a free pixel downstream of an object show a release that a walk
arriving there from elsewhere never sees, and vice versa. The likelihood therefore has, per move, a
chance ``rho`` that the reading has nothing to do with the sweep's at that pixel, and per sample a
two-component zero-mean Gaussian mixture for the residual ``e = o - E[b, a, s]``:

    log p(e_k) = log[(1 - w) N(e_k; 0, sigma^2 + sigma_o^2) + w N(e_k; 0, sigma_w^2 + sigma_o^2)]
    S(s) = sum_{k=1}^{2 tau} log p(o_k - E_k(s)),        S_0 = sum_k log p(o_k)    (the same with E = 0)
    L_a(s) = beta * log[(1 - rho) exp(S(s)) + rho exp(S_0)]

where ``sigma_o`` is the environment's ``observation_noise`` (added to every reading). The move-level
``rho`` bounds what a mismatch costs: no pixel scores more than ``beta log(1 / rho)`` below a pixel the
sweep found free (without it, a path-dependent mismatch over a whole move swamps the evidence of every
other move). The 2 tau samples of a move, and consecutive moves, are far from independent, so the
summed log-density overcounts the evidence; ``beta < 1``, :attr:`NoiseModel.likelihood_scale`, is the
fitted correction (a power likelihood, the project's likelihood temperature). With transition noise
``n`` the reading comes from the move actually made, not the one commanded, so the model marginalises
over it: ``log f_O(o | s, a) = log sum_d w_d exp(L_d(s))`` with ``w_a = 1 - n`` and ``w_d = n / 3``
otherwise (a state-independent prior over the direction moved, an approximation of the exact
``p(d | s_t, a)``); with ``n = 0`` it is ``L_a(s)``.

**Noise model.** :data:`DEFAULT_NOISE` was fitted by :func:`analysis.oracle.fit_noise_model` on random
walks; the command, the fitted values and the filter's scores with them are in REPRODUCTION.md ("The
simulator oracle").
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np
import torch
from torch import nn

from tactile_bayes.actions import ACTION_NAMES, MOVE_DELTAS, NUM_MOVES
from tactile_bayes.checks import (
    as_tensor,
    check_action,
    check_finite,
    check_float,
    check_image,
    check_int,
    check_prob,
    check_shape,
    check_sigma,
)

from . import sim
from .scene import Scene

# free-space moves before a sweep line enters the image (the fingertips reach ~2.2 px from the hand)
SWEEP_LEAD_IN = 4
# a user scene with objects outside the view may need a longer run-up; beyond this, give up
_MAX_LEAD_IN = 40
_STATE_BUFFER_BYTES = 64 * 2**20  # per rollout chunk: lines * steps * nstate doubles
# rad/s: an expected reading no larger than this anywhere in a move counts as free space
NULL_READING = 1e-6
_DELTAS = np.array(MOVE_DELTAS, dtype=np.int64)


# ---------------------------------------------------------------------------------------------------
# Noise model


@dataclass(frozen=True)
class NoiseModel:
    """The residual model of a move's reading around the sweep's (see the module docstring for the equation).

    Attributes:
        sigma: standard deviation of the per-sample core component, rad/s.
        outlier_weight: ``w``, the per-sample weight of the wide component, in (0, 1).
        outlier_sigma: standard deviation of the wide component, rad/s (``> sigma``).
        move_outlier: ``rho``, the probability that a whole move's reading is unrelated to the sweep's at
            that pixel (the fingers' state there depends on the path), in (0, 1).
        likelihood_scale: ``beta`` in (0, 1], the power applied to the move's likelihood (the
            likelihood temperature; the filter's own ``likelihood_scale`` multiplies on top of it).
    """

    sigma: float
    outlier_weight: float
    outlier_sigma: float
    move_outlier: float
    likelihood_scale: float

    def __post_init__(self):
        for name in ("sigma", "outlier_weight", "outlier_sigma", "move_outlier", "likelihood_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise TypeError(f"NoiseModel.{name}: expected a number, got {type(v).__name__}")
            if not math.isfinite(float(v)):
                raise ValueError(f"NoiseModel.{name}: expected a finite number, got {v}")
        if not self.sigma > 0:
            raise ValueError(f"NoiseModel.sigma: expected a positive standard deviation, got {self.sigma}")
        for name in ("outlier_weight", "move_outlier"):
            if not 0 < getattr(self, name) < 1:
                raise ValueError(
                    f"NoiseModel.{name}: expected a probability in (0, 1), got {getattr(self, name)}"
                )
        if not self.outlier_sigma > self.sigma:
            raise ValueError(
                f"NoiseModel.outlier_sigma: expected a standard deviation > sigma = {self.sigma}, "
                f"got {self.outlier_sigma}"
            )
        if not 0 < self.likelihood_scale <= 1:
            raise ValueError(
                f"NoiseModel.likelihood_scale: expected a power in (0, 1], got {self.likelihood_scale}"
            )

    def sample_log_density(self, residual: torch.Tensor, extra_variance: float = 0.0) -> torch.Tensor:
        """Elementwise ``log p(e) = log[(1 - w) N(e; 0, s1^2) + w N(e; 0, s2^2)]``, ``s_i^2 = sigma_i^2 + extra``.

        Computed as ``log w + log N(e; 0, s2^2) + softplus(c - k e^2)`` with ``c = log((1 - w) s2 / (w s1))``
        and ``k = 1 / (2 s1^2) - 1 / (2 s2^2)``: one transcendental pair per sample, and exact in the tails.
        """
        v1 = self.sigma**2 + extra_variance
        v2 = self.outlier_sigma**2 + extra_variance
        w = self.outlier_weight
        c = math.log((1.0 - w) / w) + 0.5 * math.log(v2 / v1)
        k = 0.5 / v1 - 0.5 / v2
        q = residual * residual
        base = math.log(w) - 0.5 * math.log(2.0 * math.pi * v2)
        return torch.nn.functional.softplus(c - k * q) - q * (0.5 / v2) + base

    def move_sum(self, residual: torch.Tensor, extra_variance: float = 0.0) -> torch.Tensor:
        """``(...)`` ``S = sum_k log p(e_k)`` over the last axis of ``residual`` ``(..., 2 tau)``."""
        return self.sample_log_density(residual, extra_variance).sum(-1)

    def combine(self, s_pixel: torch.Tensor, s_free: torch.Tensor) -> torch.Tensor:
        """``beta * log[(1 - rho) exp(S(s)) + rho exp(S_0)]``: ``S(s)`` the pixel's sum, ``S_0`` free space's."""
        a = s_pixel + math.log1p(-self.move_outlier)
        b = s_free + math.log(self.move_outlier)
        return self.likelihood_scale * torch.logaddexp(a, b)

    def free_log_likelihood(self, s_free: torch.Tensor) -> torch.Tensor:
        """``beta * S_0``: :meth:`combine` where the sweep read free space (``S(s) = S_0``), exactly."""
        return self.likelihood_scale * s_free

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


# Fitted by analysis.oracle.fit_noise_model (command and fit in REPRODUCTION.md), to 3 significant digits.
DEFAULT_NOISE = NoiseModel(
    sigma=0.00137, outlier_weight=0.00651, outlier_sigma=0.702, move_outlier=0.154, likelihood_scale=0.0392
)


# ---------------------------------------------------------------------------------------------------
# Sweeping


def _entry_pixels(direction: int, n: int) -> np.ndarray:
    """``(N, 2)`` the first image pixel of each line a sweep in ``direction`` enters, line ``l`` = row or col."""
    line = np.arange(n)
    # NORTH enters at the bottom row, SOUTH at the top, EAST at the left column, WEST at the right
    edge = {0: n - 1, 1: 0, 2: 0, 3: n - 1}[direction]
    if direction in (0, 1):
        return np.stack([np.full(n, edge), line], axis=1)
    return np.stack([line, np.full(n, edge)], axis=1)


def sweep_paths(n: int, lead_in: int = SWEEP_LEAD_IN) -> np.ndarray:
    """``(4, N, N + lead_in + 1, 2)`` int pixel paths ``(row, col)`` of every sweep line.

    Line ``l`` of direction ``a`` starts ``lead_in + 1`` pixels before the image and makes ``N + lead_in``
    moves; move ``m`` (0-based) arrives at path point ``m + 1``, so points ``lead_in + 1 ..`` are the image
    pixels ``entry + j * delta_a``, ``j = 0 .. N - 1``, reached by moves ``lead_in + j``.
    """
    m = np.arange(n + lead_in + 1) - (lead_in + 1)
    return np.stack(
        [_entry_pixels(a, n)[:, None, :] + m[None, :, None] * _DELTAS[a] for a in range(NUM_MOVES)]
    )


def _free_lead_in(model, data, lay, camera: sim.Camera, n: int, lead_in: int) -> int:
    """The smallest lead-in ``>= lead_in`` (in steps of 4) whose every sweep start leaves the fingers free."""
    from .tasks.tabletop import hand_plane

    for k in range(lead_in, _MAX_LEAD_IN + 1, 4):
        starts = sweep_paths(n, k)[:, :, 0].reshape(-1, 2)
        world = hand_plane(starts.astype(np.float64), camera)
        ok = True
        for x, y in world:
            sim.set_hand(model, data, lay, (x, y, sim.HAND_HEIGHT))
            if sim.fingers_touch_objects(model, data, lay):
                ok = False
                break
        if ok:
            return k
    raise ValueError(
        f"sweep: no run-up of {lead_in}..{_MAX_LEAD_IN} pixels off the image leaves both fingers free of "
        "objects; the oracle needs free space around the camera's view (keep objects inside it)"
    )


def sweep_expected_readings(
    models: Sequence[mujoco.MjModel],
    *,
    image_size: int,
    tau: int,
    nthread: int | None = None,
    lead_in: int = SWEEP_LEAD_IN,
) -> np.ndarray:
    """``(B, 4, N, N, tau, 2)`` float32: ``E[b, a, r, c]``, the reading arriving at ``(r, c)`` moving in ``a``.

    ``models`` are compiled tabletop models (``envs.sim.scene_spec`` or an environment's own). Every line
    of every model runs as one rollout of a batched :class:`envs.sim.Stepper`; the mocap path, sampling,
    saturation and sim-failure checks are the environment's own (:mod:`envs.core.pipeline`). Raises
    ``RuntimeError`` if MuJoCo went unstable on a line (non-finite state, an automatic reset, or the hand
    off its path by more than ``sim.MAX_TRACKING_ERROR_PX``).
    """
    # imported here: envs.core is heavy to import
    from .core.pipeline import TACTILE_LIMIT, move_targets, reading_indices
    from .tasks.tabletop import hand_plane

    n, b = int(image_size), len(models)
    camera = sim.Camera(n)
    k = sim.substeps_per_move(tau)
    layouts, datas = [], []
    for i, m in enumerate(models):
        try:
            layouts.append(sim.layout(m))
        except KeyError as err:
            raise ValueError(f"models[{i}]: not a tabletop model (no hand and fingers): {err}") from err
        datas.append(mujoco.MjData(m))
    lead = max(
        _free_lead_in(m, d, lay, camera, n, lead_in) for m, d, lay in zip(models, datas, layouts, strict=True)
    )
    paths = sweep_paths(n, lead)  # (4, N, P, 2)
    moves = paths.shape[2] - 1
    world = hand_plane(paths.astype(np.float64), camera)  # (4, N, P, 2)
    commanded, target = move_targets(world, k)  # (4, N, moves, k, 2) each
    mocap_lines = np.empty((NUM_MOVES * n, moves * k, 3))
    mocap_lines[..., :2] = target.reshape(NUM_MOVES * n, moves * k, 2)
    mocap_lines[..., 2] = sim.HAND_HEIGHT
    commanded = commanded.reshape(NUM_MOVES * n, moves * k, 2)
    # the samples of the moves that arrive on the image (the lead-in's are not kept)
    sample_idx = reading_indices(k, tau, moves)[lead:]  # (N, tau)

    # initial states: hand at rest at each line's start (as set_hand places a walk's start)
    lines = []  # (model index, line index within 4N)
    states = []
    starts = world[:, :, 0].reshape(-1, 2)
    for i, (m, d, lay) in enumerate(zip(models, datas, layouts, strict=True)):
        for li, (x, y) in enumerate(starts):
            sim.set_hand(m, d, lay, (x, y, sim.HAND_HEIGHT))
            states.append(sim.get_state(m, d, lay))
            lines.append((i, li))
    states = np.stack(states)
    sigs = [sim.size_signature(m) for m in models]
    expected = np.empty((b, NUM_MOVES * n, n, tau, 2), np.float32)
    nstate = states.shape[1]
    chunk = max(1, _STATE_BUFFER_BYTES // (moves * k * nstate * 8))
    stepper = sim.Stepper(nthread=default_nthread() if nthread is None else nthread)
    pitch = camera.pitch(sim.HAND_HEIGHT)
    try:
        # rollout threads share MjData, so only models of one size signature go into one call
        for sig in dict.fromkeys(sigs):
            rows = [j for j, (i, _) in enumerate(lines) if sigs[i] == sig]
            for lo in range(0, len(rows), chunk):
                part = rows[lo : lo + chunk]
                mods = [models[lines[j][0]] for j in part]
                li = np.array([lines[j][1] for j in part])
                out = stepper.run(mods, states[part], mocap_lines[li], [sig] * len(part))
                lay = layouts[lines[part[0]][0]]
                _check_sweep(out, states[part], commanded[li], lay, pitch, [lines[j] for j in part], n)
                qv = [lay.state_qvel(dof) for dof in lay.finger_dof]
                readings = out[:, sample_idx][..., qv]  # (chunk, N, tau, 2)
                for row, j in zip(readings, part, strict=True):
                    i, line = lines[j]
                    expected[i, line] = np.clip(row, -TACTILE_LIMIT, TACTILE_LIMIT)
    finally:
        stepper.close()
    # line l of direction a, step j along it, is pixel entry_a(l) + j delta_a: scatter into (r, c)
    grid = np.empty((b, NUM_MOVES, n, n, tau, 2), np.float32)
    for a in range(NUM_MOVES):
        pix = paths[a, :, lead + 1 :]  # (N lines, N steps, 2)
        grid[:, a, pix[..., 0], pix[..., 1]] = expected[:, a * n : (a + 1) * n]
    return grid


def _check_sweep(out, states0, commanded, lay, pitch: float, lines, n: int) -> None:
    """The environment's sim-failure checks on a chunk of sweep lines; a ``RuntimeError`` naming the first."""
    from .core.pipeline import max_error_px, rollout_failures

    hq = lay.state_qpos(lay.hand_qpos)
    err = max_error_px(np.linalg.norm(out[:, :, hq : hq + 2] - commanded, axis=-1), pitch)
    failures = rollout_failures(out, states0[:, 0], err, sim.MAX_TRACKING_ERROR_PX)
    bad = [j for j, f in enumerate(failures) if f is not None]
    if bad:
        scene, line = lines[bad[0]]
        a, l = divmod(line, n)
        raise RuntimeError(
            f"sweep: MuJoCo failed on scene {scene}, direction {ACTION_NAMES[a]}, line {l} ({failures[bad[0]]}); "
            f"{len(bad)} line(s) of this chunk failed"
        )


def default_nthread() -> int:
    """Rollout threads for a sweep: one per CPU core, at most 8 (the benchmark's default)."""
    return min(8, os.cpu_count() or 1)


# ---------------------------------------------------------------------------------------------------
# The model


class OracleEncoding(NamedTuple):
    """What :meth:`SimulatedObservationModel.encode_image` returns: the checked images' expected readings.

    ``expected`` ``(B, 4, H, W, 2 tau)``: the sweep's readings flattened per move (finger-major last axis
    as ``reading.reshape(2 tau)``).
    """

    expected: torch.Tensor


class SimulatedObservationModel(nn.Module):
    """Oracle f_O from readings measured in the simulator on each episode's own scene (module docstring).

    An upper reference for image-conditioned models, not a deployable filter: it needs the simulator and
    the true scene. It holds the maps of the ``B`` episodes it was built for, in order; a filter using it
    must be reset on exactly those episodes' depth images (:meth:`encode_image` checks).

    Args:
        expected: ``(B, 4, H, W, tau, 2)`` expected readings ``E[b, a, r, c]`` (see
            :func:`sweep_expected_readings`).
        depth: ``(B, H, W)`` the normalised depth images of those scenes (what the filter is reset with).
        noise: the residual model (default :data:`DEFAULT_NOISE`).
        observation_noise: std of the Gaussian noise the environment adds to every reading, rad/s.
        transition_noise: probability that a move went another way than commanded (marginalised over).
        check_images: whether :meth:`encode_image` requires the images to equal ``depth`` (to 1e-5).
    """

    def __init__(
        self,
        expected,
        depth,
        *,
        noise: NoiseModel | None = None,
        observation_noise: float = 0.0,
        transition_noise: float = 0.0,
        check_images: bool = True,
    ):
        super().__init__()
        e = as_tensor(expected, "expected")
        check_float(e, "expected")
        if e.dim() != 6 or e.shape[1] != NUM_MOVES or e.shape[5] != 2 or e.shape[0] < 1:
            raise ValueError(f"expected: expected shape (B, 4, H, W, tau, 2), got {tuple(e.shape)}")
        check_finite(e, "expected")
        b, _, h, w, tau, _ = e.shape
        d = check_image(depth, batch=b, name="depth")
        check_shape(d, "depth", (b, h, w), f"(B, H, W) = ({b}, {h}, {w}), matching expected")
        if noise is None:
            noise = DEFAULT_NOISE
        if not isinstance(noise, NoiseModel):
            raise TypeError(f"noise: expected an envs.oracle.NoiseModel, got {type(noise).__name__}")
        self.noise = noise
        self.observation_noise = check_sigma(observation_noise, "observation_noise")
        self.transition_noise = check_prob(transition_noise, "transition_noise")
        if not isinstance(check_images, bool):
            raise TypeError(f"check_images: expected a bool, got {type(check_images).__name__}")
        self.check_images = check_images
        self.tau = int(tau)
        flat = e.to(torch.float32).reshape(b, NUM_MOVES, h, w, 2 * tau).contiguous()
        self.register_buffer("expected", flat)
        self.register_buffer("depth", d.to(torch.float32).clone())
        # Sparse layout: most pixels' expected reading is free space (analytically 0, ~1e-15 in MuJoCo), and
        # they all share one likelihood value per move. Only the others are stored and evaluated, entries
        # sorted by (episode, direction, pixel); ptr[b * 4 + a] is where (b, a)'s entries start. A free
        # pixel's E is taken as 0, which moves its log-likelihood by at most
        # beta * 2 tau * NULL_READING * max|d log p / de| nats: 0.004 at DEFAULT_NOISE (max 2830 s/rad).
        live = flat.abs().amax(dim=-1).reshape(b * NUM_MOVES, h * w) > NULL_READING
        counts = live.sum(dim=1)
        ptr = torch.zeros(b * NUM_MOVES + 1, dtype=torch.long)
        ptr[1:] = counts.cumsum(0)
        ba, pix = live.nonzero(as_tuple=True)
        self.register_buffer("_ptr", ptr)
        self.register_buffer("_live_pixel", pix)
        self.register_buffer("_live_value", flat.reshape(b * NUM_MOVES, h * w, 2 * tau)[ba, pix].contiguous())
        self.sweep_seconds: float | None = None
        self.seeds: list[int] | None = None
        self.scenes: list[Scene] | None = None

    # -- constructors ---------------------------------------------------------------------------------
    @classmethod
    def from_models(
        cls,
        models: Sequence[mujoco.MjModel],
        depth,
        *,
        tau: int = 16,
        nthread: int | None = None,
        lead_in: int = SWEEP_LEAD_IN,
        **kwargs,
    ) -> SimulatedObservationModel:
        """Sweep explicit compiled tabletop ``models`` (one per episode); ``depth`` ``(B, H, W)`` their images."""
        if isinstance(models, mujoco.MjModel) or not isinstance(models, Sequence) or not models:
            raise TypeError("models: expected a non-empty sequence of mujoco.MjModel, one per episode")
        for i, m in enumerate(models):
            if not isinstance(m, mujoco.MjModel):
                raise TypeError(f"models[{i}]: expected a mujoco.MjModel, got {type(m).__name__}")
        d = check_image(depth, batch=len(models), name="depth")
        if d.shape[1] != d.shape[2]:
            raise ValueError(f"depth: expected square images (B, N, N), got {tuple(d.shape)}")
        tau = check_int(tau, "tau", 1)
        t0 = time.perf_counter()
        e = sweep_expected_readings(models, image_size=d.shape[1], tau=tau, nthread=nthread, lead_in=lead_in)
        seconds = time.perf_counter() - t0
        out = cls(torch.from_numpy(e), d, **kwargs)
        out.sweep_seconds = seconds
        return out

    @classmethod
    def from_scenes(
        cls, scenes: Sequence[Scene], *, image_size: int = 64, tau: int = 16, **kwargs
    ) -> SimulatedObservationModel:
        """Build and sweep a model of each explicit :class:`envs.Scene` (exact depth, no depth noise)."""
        if isinstance(scenes, Scene) or not isinstance(scenes, Sequence) or not scenes:
            raise TypeError("scenes: expected a non-empty sequence of envs.Scene, one per episode")
        camera = sim.Camera(check_int(image_size, "image_size", 1))
        models, depth = [], []
        for i, s in enumerate(scenes):
            if not isinstance(s, Scene):
                raise TypeError(f"scenes[{i}]: expected an envs.Scene, got {type(s).__name__}")
            m = sim.compile_spec(sim.scene_spec(s, camera))
            depth_m = sim.capture_depth(m, mujoco.MjData(m), sim.layout(m), camera.image_size)
            models.append(m)
            depth.append(sim.normalise_depth(depth_m).astype(np.float32))
        out = cls.from_models(models, torch.from_numpy(np.stack(depth)), tau=tau, **kwargs)
        out.scenes = list(scenes)
        return out

    @classmethod
    def from_seeds(
        cls,
        scene,
        seeds: Sequence[int],
        *,
        image_size: int = 64,
        tau: int = 16,
        observation_noise: float = 0.0,
        transition_noise: float = 0.0,
        depth_noise=None,
        noise: NoiseModel | None = None,
        nthread: int | None = None,
        check_images: bool = True,
    ) -> SimulatedObservationModel:
        """The episodes an environment starts with ``reset(seed=s)`` for each ``s`` in ``seeds``.

        Episode ``i``'s scene and depth image are rebuilt by the environment's own ``setup_episode`` (of a
        walk core of the tabletop task) from ``gymnasium.utils.seeding.np_random(seeds[i])``, as
        ``env.reset(seed=...)`` and ``analysis.walks.generate_walks`` draw them; ``scene`` (a preset name or
        an :class:`envs.Scene`), ``image_size``, ``tau`` and ``depth_noise`` must be the walks' own.
        """
        from gymnasium.utils import seeding

        from .tasks.tabletop import TabletopCore

        if isinstance(seeds, (str, bytes)) or not isinstance(seeds, Sequence) or len(seeds) == 0:
            raise TypeError(f"seeds: expected a non-empty sequence of non-negative integers, got {seeds!r}")
        clean = []
        for i, s in enumerate(seeds):
            if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or int(s) < 0:
                raise ValueError(f"seeds[{i}]: expected a non-negative integer, got {s!r}")
            clean.append(int(s))
        core = TabletopCore(
            num_envs=len(clean),
            task="walk",
            scene=scene,
            filter="uniform",
            depth_noise=depth_noise,
            image_size=image_size,
            tau=tau,
        )
        try:
            for i, s in enumerate(clean):
                core.setup_episode(i, seeding.np_random(s)[0])
            models = [r.model for r in core.rows]
            depth = torch.from_numpy(np.stack([r.depth for r in core.rows]))
            scenes = [r.scene for r in core.rows]
        finally:
            core.close()
        out = cls.from_models(
            models,
            depth,
            tau=tau,
            nthread=nthread,
            noise=noise,
            observation_noise=observation_noise,
            transition_noise=transition_noise,
            check_images=check_images,
        )
        out.seeds, out.scenes = clean, scenes
        return out

    # -- properties -------------------------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.expected.shape[0]

    @property
    def grid_shape(self) -> tuple[int, int]:
        return tuple(self.expected.shape[2:4])

    def expected_readings(self) -> torch.Tensor:
        """``(B, 4, H, W, tau, 2)`` the sweep's readings ``E[b, a, r, c]`` (a view: read it, do not write it;
        the likelihood evaluates a packed copy made at construction)."""
        b, a, h, w, _ = self.expected.shape
        return self.expected.view(b, a, h, w, self.tau, 2)

    @property
    def config(self) -> dict:
        return {
            "noise": self.noise.as_dict(),
            "observation_noise": self.observation_noise,
            "transition_noise": self.transition_noise,
            "tau": self.tau,
        }

    # -- filter interface ---------------------------------------------------------------------------------
    def encode_image(self, image) -> OracleEncoding:
        """Check that ``image`` ``(B, H, W)`` are the depth images of the ``B`` scenes this model was built for."""
        b, (h, w) = self.batch_size, self.grid_shape
        t = as_tensor(image, "image")
        check_float(t, "image")
        if t.dim() != 3 or tuple(t.shape[1:]) != (h, w):
            raise ValueError(f"image: expected shape (B, H, W) = ({b}, {h}, {w}), got {tuple(t.shape)}")
        if t.shape[0] != b:
            raise ValueError(
                f"image: this oracle holds the expected readings of {b} episode(s) and must be used with "
                f"exactly those (B = {b}), got B = {t.shape[0]}; build one oracle per batch of episodes"
            )
        check_finite(t, "image")
        if self.check_images:
            diff = (t.to(self.depth.device, torch.float32) - self.depth).abs().flatten(1).amax(dim=1)
            bad = (diff > 1e-5).nonzero().flatten().tolist()
            if bad:
                raise ValueError(
                    f"image: episode(s) {bad} do not show the scene this oracle was built for (largest "
                    f"|depth difference| {float(diff[bad[0]]):.3g}); the images must be in the order of the "
                    "seeds / scenes given at construction (or build with check_images=False)"
                )
        return OracleEncoding(self.expected)

    def forward(self, observation, action, image) -> torch.Tensor:
        """``(B, H, W)`` ``log f_O(o | s, a)`` for every pixel ``s`` (module docstring).

        Args:
            observation: ``(B, tau, 2)`` float readings of one pixel move, finite.
            action: ``(B,)`` integer commanded direction, 0..3.
            image: :meth:`encode_image`'s result, or the raw ``(B, H, W)`` depth images (checked here).
        """
        enc = image if isinstance(image, OracleEncoding) else self.encode_image(image)
        e = enc.expected
        b = e.shape[0]
        o = as_tensor(observation, "observation", device=e.device)
        check_float(o, "observation")
        check_shape(
            o, "observation", (b, self.tau, 2), f"(B, tau, 2) = ({b}, {self.tau}, 2): one reading per episode"
        )
        check_finite(o, "observation")
        a = check_action(action, b, device=e.device)
        o = o.to(torch.float32).reshape(b, 2 * self.tau)
        if self.transition_noise == 0.0:
            return self._direction_log_likelihood(o, a)
        n = self.transition_noise
        per_dir = torch.stack(
            [self._direction_log_likelihood(o, torch.full_like(a, d)) for d in range(NUM_MOVES)], dim=1
        )  # (B, 4, H, W)
        log_w = torch.full((b, NUM_MOVES), math.log(n / (NUM_MOVES - 1)) if n > 0 else -math.inf)
        log_w[torch.arange(b), a.cpu()] = math.log1p(-n) if n < 1 else -math.inf
        return torch.logsumexp(per_dir + log_w.to(o.device)[:, :, None, None], dim=1)

    def _direction_log_likelihood(self, o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``(B, H, W)`` ``log f_O(o | s, moved in a)``: ``o`` ``(B, 2 tau)``, ``a`` ``(B,)`` long."""
        b, (h, w) = o.shape[0], self.grid_shape
        var = self.observation_noise**2
        s_free = self.noise.move_sum(o, var)  # (B,): the sum where E = 0
        out = self.noise.free_log_likelihood(s_free)[:, None].repeat(1, h * w)
        ba = torch.arange(b, device=o.device) * NUM_MOVES + a
        start, count = self._ptr[ba], self._ptr[ba + 1] - self._ptr[ba]
        total = int(count.sum())
        if total:
            row = torch.repeat_interleave(torch.arange(b, device=o.device), count, output_size=total)
            first = torch.cumsum(count, 0) - count  # where row's entries begin in the gathered list
            entry = start[row] + torch.arange(total, device=o.device) - first[row]
            s_live = self.noise.move_sum(o[row] - self._live_value[entry], var)
            out[row, self._live_pixel[entry]] = self.noise.combine(s_live, s_free[row])
        return out.reshape(b, h, w)
