"""The multi-level policy: chained filters, a base module and residual modules summed pre-squash.

Policy (the paper's eq. 9; levels 0-based here, 0 = coarsest): with ``f`` active filters
the input window is taken to live at level ``f``; ``hats = filter_chain(s^p, filters[:f])`` gives
``hats[j]`` at every level j <= f, and

- base module:        ``(mu_0, log_std_0) = g_0(hats[0] + s^i)`` (``+`` = concatenation),
- residual module r:  ``(mu_r, log_std_r) = g_r((hats[r] - hats[r-1]) + s^i)``, r = 1..n_res,

each a Gaussian in pre-squash space. The modules' Gaussians are independent and are summed:

    u = sum_r u_r,  u ~ N(sum_r mu_r, sum_r std_r^2),  a = tanh(u),

so the policy is one diagonal Gaussian followed by one tanh and ``log pi(a|s)`` is exact
(change of variables with the stable tanh log-determinant, :mod:`mlprl.rl.distributions`). The total
log std is ``0.5 * logsumexp_r(2 log_std_r)`` (exactly ``log_std_0`` when no residual is
active). Each residual module starts with its mean head at exactly zero (weights and bias) and
its log-std head at a constant ``residual_init_log_std`` (weights zero), so adding it leaves the
deterministic action ``tanh(sum mu)`` unchanged bit for bit and the variance practically
unchanged (exp(2 * -5) = 4.5e-5 added), while the variance stays trainable.

All modules of all levels exist from construction (the checkpoint layout never changes);
``n_filters`` and ``n_residuals`` (saved buffers) say how many are active. A filter can be
bypassed (``filter_bypassed``, a saved buffer; set by the progressive trainer's stage gate when
a filter stage made the policy worse): it then passes its input through unchanged, so the level
below sees the window as is and that level's residual module sees only ``0 + s^i``. A residual
module can be reset to its initial no-op state (:meth:`reset_residual`).

Rows of a coarser level (:meth:`MultiLevelPolicy.rows_at`): within the context, the rows of a
batch marked by a mask are treated as states of a coarser level, where fewer modules were active
(for level 0: the base alone on the raw window): ``sample``, ``deterministic`` and
``filtered_obs`` give those rows the coarser policy's values, the other rows the active policy's.
The residual stage's critic update uses it for the previous resolution's transitions in its batch
(``residual_prior_fraction``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import torch
from torch import nn

from mlprl.rl.actor import SquashedGaussianActor
from mlprl.rl.distributions import squashed_gaussian_sample
from mlprl.rl.fast_kernels import fused_squashed_gaussian_sample
from mlprl.rl.filters import AutoEncoderFilter, filter_chain, filter_loss
from mlprl.rl.obs import ObsLayout


class MultiLevelPolicy(nn.Module):
    """Filters + base + residual Gaussian modules for ``n_levels`` resolution levels.

    Implements the SAC actor interface (``sample``, ``deterministic``) of :mod:`mlprl.rl.actor`,
    with its ``fast`` switch (fused or plain sample; SAC sets it on this and on every module).

    Args:
        layout: sizes of the window s^p and of s^i in the flat observation.
        action_dim: size of the action.
        n_levels: number of resolution levels m (>= 1); m - 1 filters and residual modules.
        hidden_sizes: hidden widths of each policy module.
        log_std_bounds: clamp range of each module's log std.
        bottleneck_dim: width of each filter's code.
        filter_hidden_sizes: each filter's encoder hidden widths.
        residual_init_log_std: initial log std of a residual module (mean starts at 0).
        fast: fused forwards (see :mod:`mlprl.rl.actor`); the same values.
        residual_input: what a residual module sees besides s^i: ``"filter_residual"``
            (``hats[k] - hats[k-1]``, the paper) or ``"window"`` (``hats[k]``).
        residual_bound: None (the paper: a residual module's mean ``m`` is added as is) or
            beta > 0: the added mean is ``beta * std_0 * tanh(m)``, with ``std_0`` the base
            module's std at that state (a residual bounded to beta of the base's own std).
    """

    def __init__(
        self,
        layout: ObsLayout,
        action_dim: int,
        n_levels: int,
        hidden_sizes: Sequence[int] = (256, 256),
        log_std_bounds: tuple[float, float] = (-20.0, 2.0),
        bottleneck_dim: int = 8,
        filter_hidden_sizes: Sequence[int] = (64,),
        residual_init_log_std: float = -5.0,
        fast: bool = True,
        residual_input: str = "filter_residual",
        residual_bound: float | None = None,
    ) -> None:
        super().__init__()
        if n_levels < 1:
            raise ValueError(f"n_levels must be >= 1, got {n_levels}")
        if not log_std_bounds[0] <= residual_init_log_std <= log_std_bounds[1]:
            raise ValueError(
                f"residual_init_log_std must be in log_std_bounds {log_std_bounds},"
                f" got {residual_init_log_std}"
            )
        if residual_input not in ("filter_residual", "window"):
            raise ValueError(
                f"residual_input must be 'filter_residual' or 'window', got {residual_input!r}"
            )
        if residual_bound is not None and not residual_bound > 0:
            raise ValueError(f"residual_bound must be > 0 or None, got {residual_bound}")
        self.residual_input = residual_input
        self.residual_bound = None if residual_bound is None else float(residual_bound)
        self.layout = layout
        self.action_dim = int(action_dim)
        self.n_levels = int(n_levels)
        self.fast = bool(fast)
        d = layout.flat_dim
        self.base = SquashedGaussianActor(d, action_dim, hidden_sizes, log_std_bounds, fast)
        self.residuals = nn.ModuleList(
            SquashedGaussianActor(d, action_dim, hidden_sizes, log_std_bounds, fast)
            for _ in range(n_levels - 1)
        )
        self.filters = nn.ModuleList(
            AutoEncoderFilter(layout.proprio_dim, bottleneck_dim, filter_hidden_sizes)
            for _ in range(n_levels - 1)
        )
        self.register_buffer("n_filters", torch.zeros((), dtype=torch.long))
        self.register_buffer("n_residuals", torch.zeros((), dtype=torch.long))
        self.register_buffer("filter_bypassed", torch.zeros(n_levels - 1, dtype=torch.bool))
        self._residual_init_log_std = float(residual_init_log_std)
        self._identity = nn.Identity()
        self._rows: tuple[torch.Tensor, int, int] | None = None
        """Set inside :meth:`rows_at`: (mask (B,), n_filters, n_residuals) of the marked rows."""
        self._bypassed: tuple[bool, ...] = (False,) * (n_levels - 1)
        """Host copy of ``filter_bypassed`` (refreshed when the flags are set or loaded), so a
        forward pass does not read the buffer back from its device."""
        with torch.no_grad():
            for k in range(1, n_levels):
                self.reset_residual(k)

    # ------------------------------------------------------------------ active modules
    def set_active(self, n_filters: int, n_residuals: int) -> None:
        """Activate the first ``n_filters`` filters and ``n_residuals`` residual modules."""
        if not 0 <= n_filters <= self.n_levels - 1:
            raise ValueError(f"n_filters must be in [0, {self.n_levels - 1}], got {n_filters}")
        if not 0 <= n_residuals <= n_filters:
            raise ValueError(
                f"n_residuals must be in [0, n_filters={n_filters}], got {n_residuals}"
            )
        self.n_filters.fill_(n_filters)
        self.n_residuals.fill_(n_residuals)

    def set_filter_bypassed(self, j: int, bypassed: bool) -> None:
        """Make ``filters[j]`` (level j+1 -> j) pass its input through unchanged, or undo that."""
        if not 0 <= j < self.n_levels - 1:
            raise ValueError(f"filter index must be in [0, {self.n_levels - 2}], got {j}")
        self.filter_bypassed[j] = bool(bypassed)
        self._bypassed = tuple(self.filter_bypassed.tolist())

    @torch.no_grad()
    def reset_residual(self, k: int) -> None:
        """Return the residual module of level ``k`` (1-based) to its initial no-op state: mean
        head exactly zero, log-std head constant ``residual_init_log_std`` (its hidden layers are
        kept; with zero heads they do not affect the output)."""
        if not 1 <= k <= self.n_levels - 1:
            raise ValueError(f"residual level must be in [1, {self.n_levels - 1}], got {k}")
        res = self.residuals[k - 1]
        res.mean_head.weight.zero_()
        res.mean_head.bias.zero_()
        res.log_std_head.weight.zero_()
        res.log_std_head.bias.fill_(self._residual_init_log_std)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:  # noqa: ANN001
        # checkpoints written before filter bypassing existed have no such buffer: none bypassed
        state_dict.setdefault(prefix + "filter_bypassed", torch.zeros_like(self.filter_bypassed))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._bypassed = tuple(self.filter_bypassed.tolist())

    @contextlib.contextmanager
    def rows_at(self, mask: torch.Tensor, n_filters: int, n_residuals: int) -> Iterator[None]:
        """Within the block, the rows where ``mask`` (B,) is True are states of a coarser level
        whose policy has ``n_filters`` filters and ``n_residuals`` residual modules (e.g. 0, 0:
        the base alone on the raw window): ``sample``, ``deterministic`` (without explicit
        module counts) and ``filtered_obs`` of a batch of B rows give them that policy's values,
        the other rows the active policy's. Batches of another size raise ValueError."""
        mask = torch.as_tensor(mask, dtype=torch.bool)
        if mask.ndim != 1:
            raise ValueError(f"mask must be 1-D (B,), got shape {tuple(mask.shape)}")
        f, r = self.active
        if not 0 <= n_residuals <= n_filters <= f:
            raise ValueError(
                f"need 0 <= n_residuals ({n_residuals}) <= n_filters ({n_filters}) <= the active"
                f" filters ({f})"
            )
        if self._rows is not None:
            raise RuntimeError("rows_at does not nest")
        self._rows = (mask, int(n_filters), int(n_residuals))
        try:
            yield
        finally:
            self._rows = None

    def _marked_rows(self, obs: torch.Tensor) -> tuple[torch.Tensor, int, int] | None:
        if self._rows is None:
            return None
        mask, f, r = self._rows
        if obs.shape[0] != mask.shape[0]:
            raise ValueError(
                f"rows_at was given a mask of {mask.shape[0]} rows, got a batch of {obs.shape[0]}"
            )
        return mask.to(obs.device).unsqueeze(-1), f, r

    @property
    def active(self) -> tuple[int, int]:
        """``(n_filters, n_residuals)``."""
        return int(self.n_filters), int(self.n_residuals)

    # ------------------------------------------------------------------ forward pieces
    def _split(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p = self.layout.proprio_dim
        return obs[..., :p], obs[..., p:]

    def windows(self, obs: torch.Tensor, n_filters: int | None = None) -> list[torch.Tensor]:
        """``hats`` of :func:`mlprl.rl.filters.filter_chain` for the active (or given) filters."""
        f = self.active[0] if n_filters is None else n_filters
        window, _ = self._split(obs)
        chain = [self._identity if self._bypassed[j] else self.filters[j] for j in range(f)]
        return filter_chain(window, chain)

    def gaussian_params(
        self, obs: torch.Tensor, n_filters: int | None = None, n_residuals: int | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-squash ``(mean, log_std)`` of the summed Gaussian (active modules unless given;
        inside :meth:`rows_at` without given counts, the marked rows get the coarser policy's)."""
        marked = self._marked_rows(obs) if n_filters is None and n_residuals is None else None
        if marked is not None:
            sel, f0, r0 = marked
            mean, log_std = self._gaussian_params(obs, None, None)
            mean0, log_std0 = self._gaussian_params(obs, f0, r0)
            return torch.where(sel, mean0, mean), torch.where(sel, log_std0, log_std)
        return self._gaussian_params(obs, n_filters, n_residuals)

    def _gaussian_params(
        self, obs: torch.Tensor, n_filters: int | None, n_residuals: int | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        f_act, r_act = self.active
        f = f_act if n_filters is None else int(n_filters)
        r = r_act if n_residuals is None else int(n_residuals)
        if not 0 <= r <= f <= self.n_levels - 1:
            raise ValueError(
                f"need 0 <= n_residuals ({r}) <= n_filters ({f}) <= {self.n_levels - 1}"
            )
        mean, log_std, offsets, log_stds = self._module_params(obs, f, r)
        if r == 0:
            return mean, log_std
        for m_k in offsets:
            mean = mean + m_k
        log_vars = [2.0 * log_std, *(2.0 * ls_k for ls_k in log_stds)]
        return mean, 0.5 * torch.logsumexp(torch.stack(log_vars), dim=0)

    def _module_params(
        self, obs: torch.Tensor, f: int, r: int
    ) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor], list[torch.Tensor]]:
        """Base ``(mean, log_std)`` and, per residual module 1..r, its added mean (bounded when
        ``residual_bound`` is set) and its log std."""
        _, task = self._split(obs)
        hats = self.windows(obs, f)
        mean, log_std = self.base.gaussian_params(torch.cat((hats[0], task), -1))
        offsets, log_stds = [], []
        for k in range(1, r + 1):
            seen = hats[k] - hats[k - 1] if self.residual_input == "filter_residual" else hats[k]
            m_k, ls_k = self.residuals[k - 1].gaussian_params(torch.cat((seen, task), -1))
            if self.residual_bound is not None:
                m_k = self.residual_bound * log_std.detach().exp() * torch.tanh(m_k)
            offsets.append(m_k)
            log_stds.append(ls_k)
        return mean, log_std, offsets, log_stds

    def residual_offset(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The active residual modules' total pre-squash mean offset from the base's mean and the
        base's std, both (B, A): the quantities of the residual stage's pull towards the base."""
        f, r = self.active
        mean, log_std, offsets, _ = self._module_params(obs, f, r)
        total = torch.zeros_like(mean)
        for m_k in offsets:
            total = total + m_k
        return total, log_std.exp()

    # ------------------------------------------------------------------ actor interface
    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised action ``tanh(u)`` and its exact log-probability (B,)."""
        mean, log_std = self.gaussian_params(obs)
        if self.fast:
            return fused_squashed_gaussian_sample(mean, log_std, generator)
        return squashed_gaussian_sample(mean, log_std, generator)

    def deterministic(
        self, obs: torch.Tensor, n_filters: int | None = None, n_residuals: int | None = None
    ) -> torch.Tensor:
        """``tanh(sum of means)``: the evaluation action."""
        return torch.tanh(self.gaussian_params(obs, n_filters, n_residuals)[0])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.deterministic(obs)

    # ------------------------------------------------------------------ critic input, filter loss
    def filtered_obs(self, obs: torch.Tensor) -> torch.Tensor:
        """``hats[0] + s^i``: the fully filtered state (what the critic sees in 'filtered' mode;
        inside :meth:`rows_at`, the marked rows through the coarser level's filters only)."""
        _, task = self._split(obs)
        out = torch.cat((self.windows(obs)[0], task), -1)
        marked = self._marked_rows(obs)
        if marked is None:
            return out
        sel, f0, _ = marked
        return torch.where(sel, torch.cat((self.windows(obs, f0)[0], task), -1), out)

    def filter_loss(self, obs: torch.Tensor, level_gamma: float = 0.5) -> torch.Tensor:
        """J_F of the active filter chain on a batch of flat observations."""
        return filter_loss(self.windows(obs), level_gamma)

    # ------------------------------------------------------------------ parameter groups
    def base_parameters(self) -> list[nn.Parameter]:
        return list(self.base.parameters())

    def filter_parameters(self, j: int) -> list[nn.Parameter]:
        """Parameters of ``filters[j]`` (maps level j+1 into level j)."""
        return list(self.filters[j].parameters())

    def residual_parameters(self, k: int) -> list[nn.Parameter]:
        """Parameters of the residual module of level ``k`` (1-based: ``residuals[k-1]``)."""
        return list(self.residuals[k - 1].parameters())
