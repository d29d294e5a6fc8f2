"""Motion models f_T: the prediction step of the grid Bayes filter.

Both models here are *displacement kernels*: under action ``a`` the state moves from ``s`` to
``s + o`` with probability ``w_a[o]`` for offsets ``o`` in a ``k x k`` window, and a move that would
leave the grid leaves the state where it is. The prediction is then

    bel'(s') = sum_o w_a[o] bel(s' - o) [s' - o on grid]  +  bel(s') * stay_a(s'),
    stay_a(s) = sum_{o : s + o off grid} w_a[o],

which conserves probability mass exactly whenever ``sum_o w_a[o] = 1``. It is evaluated in log space
(a log-sum-exp over the ``k^2 + 1`` terms), so cells whose probability underflows float32 keep their
log-probability and a sharp likelihood later can still revive them.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .actions import MOVE_DELTAS, NUM_MOVES
from .base import exp_flush
from .checks import check_action, check_shape
from .registry import register_model

BOUNDARIES = ("stay", "exit")


class KernelTransition(nn.Module):
    """Base class: a per-action ``k x k`` displacement kernel with a boundary rule (:attr:`boundary`).

    Subclasses implement :meth:`log_kernel`. ``kernel[a, i, j]`` is the probability of the displacement
    ``(i - k // 2, j - k // 2)`` (rows, cols) under action ``a``.
    """

    def __init__(self, num_actions: int, kernel_size: int):
        super().__init__()
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"kernel_size: expected an odd integer >= 1, got {kernel_size}")
        if num_actions < 1:
            raise ValueError(f"num_actions: expected >= 1, got {num_actions}")
        self.num_actions = int(num_actions)
        self.kernel_size = int(kernel_size)
        self._off_grid_cache: dict[tuple, torch.Tensor] = {}
        self._plan_cache: dict[tuple, tuple] = {}
        self._boundary = "stay"

    @property
    def boundary(self) -> str:
        """What a displacement that would leave the grid does.

        ``"stay"`` (the default): the state stays where it was, as for a hand blocked at the edge of its
        workspace: ``p(s | s, a) = w_a[0, 0] + sum_{o : s + o off grid} w_a[o]``. ``"exit"``: the state
        leaves the grid and its probability is lost, ``p(s | s, a) = w_a[0, 0]``, so that the belief,
        once normalised, is conditioned on the state still being on the grid: right for an environment
        whose episode ends when the hand leaves the image, and what a convolution with zero padding (the
        paper's ``f_T``) computes. A runtime setting of the model, not a learned parameter: it is not
        part of :attr:`config`.
        """
        return self._boundary

    @boundary.setter
    def boundary(self, value: str) -> None:
        if value not in BOUNDARIES:
            raise ValueError(f"boundary: expected one of {BOUNDARIES}, got {value!r}")
        self._boundary = value

    def log_kernel(self) -> torch.Tensor:
        """``(A, k, k)`` log-probabilities of each displacement, each action's summing to 1."""
        raise NotImplementedError

    def kernel(self) -> torch.Tensor:
        return self.log_kernel().exp()

    # -- the boundary rule ------------------------------------------------------------------------
    def _off_grid(self, h: int, w: int, device, dtype) -> torch.Tensor:
        """``(k*k, H*W)`` mask, 1 where displacement ``o`` leaves the grid from cell ``s``."""
        key = (h, w, str(device), dtype)
        if key not in self._off_grid_cache:
            r = self.kernel_size // 2
            d = torch.arange(-r, r + 1, device=device)
            rows = torch.arange(h, device=device)[None, :, None] + d[:, None, None]  # (k, H, 1)
            cols = torch.arange(w, device=device)[None, None, :] + d[:, None, None]  # (k, 1, W)
            off_r = (rows < 0) | (rows >= h)
            off_c = (cols < 0) | (cols >= w)
            mask = off_r[:, None, :, :] | off_c[None, :, :, :]  # (k, k, H, W)
            self._off_grid_cache[key] = mask.reshape(-1, h * w).to(dtype)
        return self._off_grid_cache[key]

    def log_stay(self, h: int, w: int, device=None, dtype=torch.float32) -> torch.Tensor:
        """``(A, H, W)``: log of the probability of ending where one started, per action and cell,

            log( w_a[0, 0] + sum_{o : s + o off grid} w_a[o] )     (boundary "stay")
            log( w_a[0, 0] )                                       (boundary "exit"),

        the zero displacement plus, under "stay", every move that would leave the grid. It is the weight
        of the centre tap of the prediction, which the "stay" rule makes cell-dependent.
        """
        log_k = self.log_kernel().to(dtype)
        if device is not None:
            log_k = log_k.to(device)
        k, r = self.kernel_size, self.kernel_size // 2
        mask = self._off_grid(h, w, log_k.device, dtype)
        kern = log_k.flatten(1).exp()
        stay = kern[:, r * k + r, None] + (kern @ mask if self._boundary == "stay" else 0.0)  # (A, H*W)
        stay = stay.expand(-1, h * w)
        # clamp before the log so cells with nothing to keep (stay = 0) give -inf without a NaN gradient
        out = torch.where(stay > 0, stay.clamp_min(1e-38).log(), torch.full_like(stay, -math.inf))
        return out.reshape(-1, h, w)

    # -- prediction ----------------------------------------------------------------------------------
    def forward(self, log_belief: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Predicted log-belief ``(B, H, W)`` from ``log_belief`` ``(B, H, W)`` and ``action`` ``(B,)``."""
        check_shape(log_belief, "log_belief", (None, None, None), "(B, H, W)")
        action = check_action(action, log_belief.shape[0], self.num_actions, device=log_belief.device)
        return self.predict_log(log_belief, action)

    def predict_log(self, log_belief: torch.Tensor, action: torch.Tensor, maps=None) -> torch.Tensor:
        """:meth:`forward` without its input checks, for a caller that has validated ``log_belief``
        ``(B, H, W)`` and ``action`` ``(B,)`` long in ``0 .. num_actions - 1`` (a filter's own steps).

        When every action's kernel is a single displacement of probability 1 (a noise-free or pruned
        kernel, as shipped) the prediction is a gather of each filter's shifted grid plus the stay rule on
        the one edge the move leaves, one pass over the grid (:meth:`single_tap_plan`); otherwise the
        general log-sum-exp over the kernel's taps. ``maps`` is this move's entry of :meth:`move_maps`
        (computed for several moves at once), or None.
        """
        b, h, w = log_belief.shape
        if maps is None:
            all_maps = self.move_maps(action[:, None], h, w, log_belief.device, log_belief.dtype)
            if all_maps is None:
                return self._predict_general(log_belief, action)
            maps = all_maps[0]
        src, entry, edge = maps
        flat = log_belief.reshape(b, h * w)
        moved = flat.gather(1, src)
        if entry is not None:
            moved.scatter_(1, entry, -math.inf)
        if edge is not None and self._boundary == "stay":
            # a move that would leave the grid keeps the state: log(p(arrived) + p(stayed)) there (under
            # "exit" what leaves is gone, and the edge cells hold only what arrived)
            moved.scatter_(1, edge, torch.logaddexp(moved.gather(1, edge), flat.gather(1, edge)))
        return moved.view(b, h, w)

    def move_maps(self, actions: torch.Tensor, h: int, w: int, device=None, dtype=torch.float32):
        """Each move's ``(src, entry, edge)`` index maps (see :meth:`single_tap_plan`) for ``actions``
        ``(B, M)``, selected for all ``M`` moves at once; None when the kernels are not single taps or the
        kernel is being trained (gradients flow only through the general path)."""
        if torch.is_grad_enabled() and self._has_grad():
            return None
        plan = self.single_tap_plan(h, w, device, dtype)
        if plan is None:
            return None
        b, m = actions.shape
        if m > 1 and bool((actions == actions[:, :1]).all()):
            # every move repeats its filter's action (an environment's agent step): one selection serves
            # all M moves, M times fewer (B, H*W) index rows copied
            picked = [None if t is None else torch.index_select(t, 0, actions[:, 0]) for t in plan]
            return [tuple(picked)] * m
        # move-major, so move k's maps are one contiguous block; index_select, not plan[i][actions]:
        # advanced indexing is ~4x slower on these shapes
        flat = actions.t().reshape(-1)
        picked = [None if t is None else torch.index_select(t, 0, flat).view(m, b, -1) for t in plan]
        return [tuple(None if t is None else t[k] for t in picked) for k in range(m)]

    def _has_grad(self) -> bool:
        return any(p.requires_grad for p in self.parameters())

    def single_tap_plan(self, h: int, w: int, device=None, dtype=torch.float32):
        """Index maps of the single-tap prediction, or None when some action's kernel has more than one tap.

        Returns ``(src, entry, edge)``: ``src`` ``(A, H*W)`` the source cell of each cell, ``entry``
        ``(A, n)`` the cells no state can move into (they get probability 0) and ``edge`` ``(A, m)`` the
        cells whose move would leave the grid (the state stays), or None where no action has any. Rows
        shorter than the longest repeat their first index. Cached per grid and rebuilt when the
        parameters, buffers or ``config`` change (a kernel being trained, ``min_prob`` changed).
        """
        state = [t.detach() for t in (*self.parameters(), *self.buffers())]
        key = (h, w, str(device), dtype, tuple(sorted(self.config.items())))
        hit = self._plan_cache.get(key)
        if (
            hit is not None
            and len(hit[0]) == len(state)
            and all(a.shape == b.shape and torch.equal(a, b) for a, b in zip(hit[0], state, strict=True))
        ):
            return hit[1]
        plan = self._build_plan(h, w, device)
        self._plan_cache[key] = ([t.clone() for t in state], plan)
        return plan

    def _build_plan(self, h: int, w: int, device):
        with torch.no_grad():
            log_k = self.log_kernel().detach().double().cpu().flatten(1)  # (A, k*k)
        k, r = self.kernel_size, self.kernel_size // 2
        finite = torch.isfinite(log_k)
        if not bool((finite.sum(dim=1) == 1).all()):
            return None
        taps = finite.float().argmax(dim=1).tolist()
        if any(float(log_k[a, t]) != 0.0 for a, t in enumerate(taps)):
            return None
        rows = torch.arange(h)[:, None].expand(h, w)
        cols = torch.arange(w)[None, :].expand(h, w)
        src, entry, edge = [], [], []
        for t in taps:
            dr, dc = t // k - r, t % k - r
            sr, sc = rows - dr, cols - dc
            inside = (sr >= 0) & (sr < h) & (sc >= 0) & (sc < w)
            src.append(torch.where(inside, sr * w + sc, rows * w + cols).flatten())
            entry.append((~inside).flatten().nonzero().flatten())
            dest_r, dest_c = rows + dr, cols + dc
            leaves = (dest_r < 0) | (dest_r >= h) | (dest_c < 0) | (dest_c >= w)
            edge.append(leaves.flatten().nonzero().flatten())

        def pad(idx: list[torch.Tensor]):
            n = max(len(i) for i in idx)
            if n == 0:
                return None
            if any(len(i) == 0 for i in idx):
                return False
            return torch.stack([torch.cat([i, i[:1].expand(n - len(i))]) for i in idx]).to(device)

        entry_t, edge_t = pad(entry), pad(edge)
        if entry_t is False or edge_t is False:
            return None
        return torch.stack(src).to(device), entry_t, edge_t

    def _predict_general(self, log_belief: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        b, h, w = log_belief.shape
        k, r = self.kernel_size, self.kernel_size // 2
        log_k = self.log_kernel().to(log_belief.dtype)[action]  # (B, k, k)
        # One term per displacement o = (dr, dc) that some filter in the batch can take: bel shifted by o
        # (padded with -inf), weighted by w[o]. Terms are combined by an elementwise log-sum-exp, which is
        # several times faster than stacking them and reducing over a strided dimension.
        centre = r * k + r
        with torch.no_grad():
            finite = torch.isfinite(log_k).flatten(1)
            finite[:, centre] = False  # the centre tap is the stay term below
            used = finite.any(dim=0).nonzero().flatten().tolist()
            single = bool((finite.sum(dim=1) <= 1).all())
        terms = [log_belief + self.log_stay(h, w, log_belief.device, log_belief.dtype)[action]]
        if single and len(used) > 1:
            # Each filter moves in one direction only (a noise-free or pruned kernel) but the batch mixes
            # directions: fill one term with each filter's own shift instead of one term per direction.
            tap = finite.float().argmax(dim=1)
            lw = log_k.flatten(1).gather(1, tap[:, None])[:, 0, None, None]  # each filter's own tap weight
            moved = None
            for idx in used:
                shifted = _shift(log_belief, idx // k - r, idx % k - r)
                mine = (tap == idx)[:, None, None]
                moved = (
                    torch.where(mine, shifted, -math.inf)
                    if moved is None
                    else torch.where(mine, shifted, moved)
                )
            moved = moved + lw
            terms.append(moved)
        else:
            for idx in used:
                dr, dc = idx // k - r, idx % k - r
                if abs(dr) >= h or abs(dc) >= w:
                    continue
                terms.append(_shift(log_belief, dr, dc) + log_k[:, idx // k, idx % k, None, None])
        return _logsumexp_terms(terms)

    def log_prob(
        self, pixel: torch.Tensor, action: torch.Tensor, next_pixel: torch.Tensor, grid_shape: tuple[int, int]
    ) -> torch.Tensor:
        """``log p(next_pixel | pixel, action)`` ``(N,)`` for integer pixels ``(N, 2)``.

        The exact likelihood a ConvTransition is fitted with; differentiable in the kernel, and free of
        the ``-inf - -inf`` NaNs that back-propagating through :meth:`forward` on one-hot beliefs gives.
        """
        h, w = grid_shape
        r = self.kernel_size // 2
        action = check_action(action, pixel.shape[0], self.num_actions, device=pixel.device)
        log_k = self.log_kernel()[action]  # (N, k, k)
        off = next_pixel.long() - pixel.long()
        inside = (off.abs() <= r).all(dim=1)
        idx = ((off[:, 0] + r) * self.kernel_size + (off[:, 1] + r)).clamp(0, self.kernel_size**2 - 1)
        lp = log_k.flatten(1).gather(1, idx[:, None])[:, 0]
        lp = torch.where(inside, lp, torch.full_like(lp, -math.inf))
        stay = self.log_stay(h, w, pixel.device, log_k.dtype)[action, pixel[:, 0].long(), pixel[:, 1].long()]
        return torch.where((off == 0).all(dim=1), stay, lp)

    @property
    def config(self) -> dict:
        return {"num_actions": self.num_actions, "kernel_size": self.kernel_size}


def _shift(log_belief: torch.Tensor, dr: int, dc: int) -> torch.Tensor:
    """``out[s] = log_belief[s - (dr, dc)]``, ``-inf`` where ``s - (dr, dc)`` is off the grid."""
    h, w = log_belief.shape[-2:]
    if abs(dr) >= h or abs(dc) >= w:
        return torch.full_like(log_belief, -math.inf)
    src = log_belief[..., max(-dr, 0) : h + min(-dr, 0), max(-dc, 0) : w + min(-dc, 0)]
    return F.pad(src, (max(dc, 0), max(-dc, 0), max(dr, 0), max(-dr, 0)), value=-math.inf)


def _logsumexp_terms(terms: list[torch.Tensor]) -> torch.Tensor:
    """``log sum_i exp(terms[i])`` elementwise, exact for -inf entries (all -inf gives -inf, never NaN).

    Written to stay on torch's fast paths: ``log(0)`` and ``isfinite`` cost 30x and 10x an addition on
    these tensors (measured), so cells whose terms are all -inf are found by one comparison and the log
    only ever sees sums >= 1 (the largest term contributes exp(0))."""
    peak = terms[0]
    for t in terms[1:]:
        peak = torch.maximum(peak, t)
    empty = peak == -math.inf  # the inputs are never NaN or +inf (validated upstream)
    safe = torch.where(empty, 0.0, peak)
    total = torch.zeros_like(peak)
    for t in terms:
        total += exp_flush(t - safe)
    return torch.where(empty, -math.inf, total.clamp_min(1.0).log() + safe)


@register_model
class ShiftTransition(KernelTransition):
    """The exact motion model of one commanded pixel move.

    p(s + d_a | s, a) = 1 - noise,   p(s + d_b | s, a) = noise / 3 for each of the three other moves b,
    and, under the default :attr:`boundary` "stay", a move that would leave the grid leaves the state at
    ``s``. ``d_a`` is ``MOVE_DELTAS[a]``.
    """

    def __init__(self, noise: float = 0.0):
        super().__init__(NUM_MOVES, 3)
        noise = float(noise)
        if not 0.0 <= noise <= 1.0 or math.isnan(noise):
            raise ValueError(f"noise: expected a probability in [0, 1], got {noise}")
        self.noise = noise
        kern = torch.zeros(NUM_MOVES, 3, 3, dtype=torch.float64)
        for a in range(NUM_MOVES):
            for b, (dr, dc) in enumerate(MOVE_DELTAS):
                kern[a, dr + 1, dc + 1] = 1.0 - noise if a == b else noise / 3.0
        self.register_buffer("_log_kernel", kern.log().float(), persistent=False)

    def log_kernel(self) -> torch.Tensor:
        return self._log_kernel

    def log_stay(self, h: int, w: int, device=None, dtype=torch.float32) -> torch.Tensor:
        # the kernel is a constant: compute the boundary map once per grid
        key = ("stay", self.boundary, h, w, str(device), dtype)
        if key not in self._off_grid_cache:
            self._off_grid_cache[key] = super().log_stay(h, w, device, dtype)
        return self._off_grid_cache[key]

    @property
    def config(self) -> dict:
        return {"noise": self.noise}


@register_model
class ConvTransition(KernelTransition):
    """The paper's learned f_T: one ``k x k`` kernel per action (a single 2-D convolution layer).

    ``w_a = softmax(logits_a)`` over the ``k^2`` displacements, so each kernel is a probability
    distribution and the prediction conserves mass; the boundary rule is ShiftTransition's. Initialised
    near the noiseless one-pixel move (0.9 on the commanded neighbour, the rest spread evenly), so an
    untrained model already predicts sensibly and training only refines it.

    ``min_prob`` (default 0: exact) drops displacements whose probability is below it and renormalises
    the rest. A kernel fitted to noise-free moves puts ~1e-5 on each of its 8 other taps; pruning them
    moves that much mass and makes the prediction 1 log-sum-exp term per action instead of 9, which is
    most of a filter step's cost.
    """

    def __init__(self, num_actions: int = NUM_MOVES, kernel_size: int = 3, min_prob: float = 0.0):
        super().__init__(num_actions, kernel_size)
        if not 0.0 <= float(min_prob) < 1.0:
            raise ValueError(f"min_prob: expected a probability in [0, 1), got {min_prob}")
        self.min_prob = float(min_prob)
        k, r = kernel_size, kernel_size // 2
        init = torch.full((num_actions, k, k), 0.1 / max(k * k - 1, 1))
        for a in range(num_actions):
            if a < len(MOVE_DELTAS) and r >= 1:
                dr, dc = MOVE_DELTAS[a]
                init[a, r + dr, r + dc] = 0.9
            else:  # actions that are not moves (or a 1x1 kernel) start as "stay"
                init[a, r, r] = 0.9
        init = init / init.flatten(1).sum(1)[:, None, None]
        self.logits = nn.Parameter(init.log())

    def log_kernel(self) -> torch.Tensor:
        lk = torch.log_softmax(self.logits.flatten(1), dim=1)
        if self.min_prob > 0:
            keep = lk >= math.log(self.min_prob)
            keep |= lk == lk.max(dim=1, keepdim=True).values  # never prune a whole kernel
            lk = torch.log_softmax(self.logits.flatten(1).masked_fill(~keep, -math.inf), dim=1)
        return lk.reshape_as(self.logits)

    @property
    def config(self) -> dict:
        return {**super().config, "min_prob": self.min_prob}
