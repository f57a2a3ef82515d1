"""Leader-follower consensus secondary control (pinning consensus on frequency and per-unit loading).

The Singhal et al. (IEEE TSG 2022) update equations were not available; this is the project's proposal from
``physics.md`` §4, documented with its derivation in ``docs/secondary-control.md``. Per agent i, every Ts:

    P*_i[k+1] = clamp(P*_i[k] + Ts·( c_f·[Σ_j a_ij (f_j - f_i) + g_i (f_ref - f_i)]
                                     + c_p·Σ_j a_ij (ρ_j - ρ_i) ),  P_min,i, P_max,i)

with ρ_i = P_i in pu of agent i's own rating (so equal ρ is sharing in proportion to ratings), a_ij the
undirected communication graph and g_i > 0 only for the leaders. The integrator state is P* itself, so the
clamp is also the anti-windup: nothing accumulates beyond a limit.

Each agent's update uses only its own and its neighbours' measurements; one object computes all agents for
convenience (the federate is one process), but a lost link really removes that information.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "AgentMeasurement",
    "AgentSpec",
    "ConsensusController",
    "ConsensusParams",
    "TopologyError",
    "quasi_static_spectral_radius",
    "unreachable_from_leaders",
]


class TopologyError(ValueError):
    """The communication graph no longer has a spanning tree rooted at the leader(s)."""


class AgentSpec(BaseModel):
    """One inverter taking part in secondary control."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = Field(min_length=1, description="agent / inverter name, e.g. 'gfm1'")
    rating_kva: float = Field(gt=0, le=1e5, allow_inf_nan=False, description="inverter rating S_i, kVA "
                              "(at most 100 MVA)")
    kind: Literal["gfm", "gfl"] = Field(description="grid-forming (droop) or grid-following (P follows P*)")
    p_min: float = Field(0.0, ge=-10.0, le=10.0, allow_inf_nan=False,
                         description="lowest P* the controller may send, pu")
    p_max: float = Field(1.0, ge=-10.0, le=10.0, allow_inf_nan=False,
                         description="highest P* the controller may send, pu")
    p_star0: float = Field(0.0, ge=-10.0, le=10.0, allow_inf_nan=False,
                           description="initial P* (pre-disturbance dispatch), pu")

    @model_validator(mode="after")
    def _check(self) -> AgentSpec:
        if not self.p_min < self.p_max:
            raise ValueError(f"agent {self.name}: need p_min < p_max, got {self.p_min} >= {self.p_max}")
        if not self.p_min <= self.p_star0 <= self.p_max:
            raise ValueError(
                f"agent {self.name}: p_star0={self.p_star0} outside [{self.p_min}, {self.p_max}]"
            )
        return self


class AgentMeasurement(BaseModel):
    """What one agent reports each period: its frequency and its active power in pu of its rating."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    f_hz: float = Field(gt=0, allow_inf_nan=False, description="measured frequency, Hz")
    p_pu: float = Field(allow_inf_nan=False, description="active power output, pu of the agent's rating")


Edge = tuple[str, str]


def _norm(edge: Edge) -> Edge:
    a, b = edge
    return (a, b) if a <= b else (b, a)


def unreachable_from_leaders(
    agents: Iterable[str], edges: Iterable[Edge], leaders: Iterable[str]
) -> set[str]:
    """Agents with no communication path to any leader (empty set ⇔ a spanning tree rooted at the leaders)."""
    nbrs: dict[str, set[str]] = {a: set() for a in agents}
    for a, b in edges:
        nbrs[a].add(b)
        nbrs[b].add(a)
    seen = set(leaders)
    stack = list(seen)
    while stack:
        for n in nbrs[stack.pop()] - seen:
            seen.add(n)
            stack.append(n)
    return set(nbrs) - seen


class ConsensusParams(BaseModel):
    """Secondary-control configuration: agents, undirected communication graph, leaders, gains, period."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    agents: list[AgentSpec] = Field(min_length=1, description="participating inverters")
    edges: list[Edge] = Field(description="undirected communication links (agent name pairs)")
    leaders: dict[str, float] = Field(
        min_length=1, description="pinned agents that know f_ref, with their pinning gain g_i (> 0)"
    )
    c_f: float = Field(4.0, ge=0, allow_inf_nan=False, description="frequency gain, pu/(Hz·s)")
    c_p: float = Field(2.0, ge=0, allow_inf_nan=False, description="power-sharing gain, 1/s")
    ts_s: float = Field(0.1, gt=0, allow_inf_nan=False, description="sampling period Ts, s")
    f_ref: float = Field(60.0, gt=0, allow_inf_nan=False, description="frequency to restore, Hz")

    @model_validator(mode="after")
    def _check(self) -> ConsensusParams:
        problems: list[str] = []
        names = [a.name for a in self.agents]
        known = set(names)
        if len(known) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            problems.append(f"duplicate agent names {dup}")
        bad_edges = [e for e in self.edges if not set(e) <= known]
        if bad_edges:
            problems.append(f"edges {bad_edges} name unknown agents (known: {sorted(known)})")
        loops = [e for e in self.edges if e[0] == e[1]]
        if loops:
            problems.append(f"self-loops {loops} are not links")
        normed = [_norm(e) for e in self.edges]
        if len(set(normed)) != len(normed):
            problems.append("an undirected link is listed twice (a-b and b-a count as the same link)")
        unknown_leaders = sorted(set(self.leaders) - known)
        if unknown_leaders:
            problems.append(f"leaders {unknown_leaders} are not agents")
        bad_gain = {k: g for k, g in self.leaders.items() if not (np.isfinite(g) and g > 0)}
        if bad_gain:
            problems.append(f"pinning gains must be finite and > 0, got {bad_gain}")
        if not problems:
            cut = unreachable_from_leaders(names, self.edges, self.leaders)
            if cut:
                problems.append(
                    f"no spanning tree from the leader(s) {sorted(self.leaders)}: {sorted(cut)} cannot be "
                    "reached; add links or pin a leader in each part"
                )
            lam = _laplacian_max_eig(names, normed)
            if self.ts_s * self.c_p * lam >= 2.0:
                problems.append(
                    f"power-sharing step unstable: Ts·c_p·λmax(L) = {self.ts_s * self.c_p * lam:.3g} >= 2; "
                    f"lower c_p below {2.0 / (self.ts_s * lam):.3g} /s or Ts"
                )
        if problems:
            raise ValueError("invalid ConsensusParams: " + "; ".join(problems))
        return self


def _laplacian(names: list[str], edges: Iterable[Edge]) -> np.ndarray:
    idx = {n: i for i, n in enumerate(names)}
    lap = np.zeros((len(names), len(names)))
    for a, b in edges:
        i, j = idx[a], idx[b]
        lap[i, j] = lap[j, i] = -1.0
        lap[i, i] += 1.0
        lap[j, j] += 1.0
    return lap


def _laplacian_max_eig(names: list[str], edges: Iterable[Edge]) -> float:
    return float(np.linalg.eigvalsh(_laplacian(names, edges))[-1]) if len(names) > 1 else 0.0


class ConsensusController:
    """Discrete-time leader-follower consensus: ``step(measurements) -> {agent: P* in pu}`` every Ts."""

    def __init__(self, params: ConsensusParams) -> None:
        self.params = params
        self._names = [a.name for a in params.agents]
        self._spec = {a.name: a for a in params.agents}
        self._links: set[Edge] = {_norm(e) for e in params.edges}
        self._p_star = {a.name: a.p_star0 for a in params.agents}
        self._isolated: set[str] = set()

    @property
    def links(self) -> frozenset[Edge]:
        """The live communication links (sorted name pairs)."""
        return frozenset(self._links)

    @property
    def p_star(self) -> dict[str, float]:
        """The last set-points sent (pu of each agent's rating)."""
        return dict(self._p_star)

    @property
    def isolated(self) -> frozenset[str]:
        """Agents cut off from every leader; they hold their last P*."""
        return frozenset(self._isolated)

    def drop_link(self, a: str, b: str, *, allow_partition: bool = False) -> frozenset[str]:
        """Remove the link a-b at run time and return the agents left without a path to a leader.

        Raises ``TopologyError`` (graph unchanged) if the loss would break the spanning tree, unless
        ``allow_partition``: then the cut-off agents hold their last P* (they have no frequency reference and
        no consensus with the rest, so integrating further would only drift).
        """
        edge = _norm((a, b))
        if edge not in self._links:
            raise ValueError(f"no live link {a}-{b}; live links: {sorted(self._links)}")
        remaining = self._links - {edge}
        cut = unreachable_from_leaders(self._names, remaining, self.params.leaders)
        if cut and not allow_partition:
            raise TopologyError(
                f"dropping {a}-{b} leaves {sorted(cut)} without a path to the leader(s) "
                f"{sorted(self.params.leaders)}; pass allow_partition=True to accept and hold their P*"
            )
        self._links = remaining
        self._isolated = cut
        return frozenset(cut)

    def restore_link(self, a: str, b: str) -> None:
        """Bring back a link from the configured graph."""
        edge = _norm((a, b))
        if edge not in {_norm(e) for e in self.params.edges}:
            raise ValueError(f"{a}-{b} is not a configured link")
        self._links.add(edge)
        self._isolated = unreachable_from_leaders(self._names, self._links, self.params.leaders)

    def step(self, measurements: Mapping[str, AgentMeasurement]) -> dict[str, float]:
        """One consensus update from every agent's measurement; returns the new P* per agent (pu)."""
        missing = sorted(set(self._names) - set(measurements))
        extra = sorted(set(measurements) - set(self._names))
        if missing or extra:
            raise ValueError(
                f"measurements must cover exactly the agents: missing {missing}, unknown {extra}"
            )
        pr = self.params
        nbrs: dict[str, list[str]] = {n: [] for n in self._names}
        for a, b in self._links:
            nbrs[a].append(b)
            nbrs[b].append(a)
        new: dict[str, float] = {}
        for i in self._names:
            if i in self._isolated:
                new[i] = self._p_star[i]
                continue
            mi = measurements[i]
            df = sum(measurements[j].f_hz - mi.f_hz for j in nbrs[i])
            df += pr.leaders.get(i, 0.0) * (pr.f_ref - mi.f_hz)
            drho = sum(measurements[j].p_pu - mi.p_pu for j in nbrs[i])
            spec = self._spec[i]
            raw = self._p_star[i] + pr.ts_s * (pr.c_f * df + pr.c_p * drho)
            new[i] = min(spec.p_max, max(spec.p_min, raw))
        self._p_star = new
        return dict(new)


def quasi_static_spectral_radius(
    params: ConsensusParams,
    droop_hz_per_pu: Mapping[str, float],
    *,
    extra_stiffness_kw_per_hz: float = 0.0,
) -> float:
    """Spectral radius of the closed loop linearised on a quasi-static island (< 1: the loop converges).

    Model (docs/secondary-control.md §2): all units share f, f - f_ref = (Σ S_i P*_i - load) / K with
    K = Σ_GFM S_i / m_i + extra stiffness (e.g. droop diesels, kW/Hz); a GFM's ρ_i = P*_i - (f - f_ref)/m_i,
    a GFL's ρ_i = P*_i. Limits are ignored. The validation in ``ConsensusParams`` cannot see the grid; this
    check needs the GFM droops, which is why it is separate: large GFLs on a weak (small-K) island make the
    sharing term move f, and the default gains can then be unstable.
    """
    names = [a.name for a in params.agents]
    gfm = [a.name for a in params.agents if a.kind == "gfm"]
    bad = sorted(set(droop_hz_per_pu) ^ set(gfm))
    if bad:
        raise ValueError(f"droop_hz_per_pu must name exactly the GFM agents {sorted(gfm)}; mismatch: {bad}")
    if any(not (np.isfinite(m) and m > 0) for m in droop_hz_per_pu.values()):
        raise ValueError(f"droops must be finite and > 0 Hz/pu, got {dict(droop_hz_per_pu)}")
    if not (np.isfinite(extra_stiffness_kw_per_hz) and extra_stiffness_kw_per_hz >= 0):
        raise ValueError(
            f"extra_stiffness_kw_per_hz must be finite and >= 0, got {extra_stiffness_kw_per_hz}"
        )
    s = np.array([a.rating_kva for a in params.agents])
    w = np.array([1.0 / droop_hz_per_pu[n] if n in droop_hz_per_pu else 0.0 for n in names])
    k = float(s @ w) + extra_stiffness_kw_per_hz
    if k <= 0:
        raise ValueError("no frequency stiffness: need at least one GFM or extra_stiffness_kw_per_hz > 0")
    g = np.array([params.leaders.get(n, 0.0) for n in names])
    lap = _laplacian(names, (_norm(e) for e in params.edges))
    ts = params.ts_s
    # x = P*: x+ = x + Ts·(-c_f·g·e - c_p·L·(x - e·w)), with e = f - f_ref = (s·x - load)/K
    feedback = np.outer(params.c_p * lap @ w - params.c_f * g, s) / k
    jac = np.eye(len(names)) - ts * params.c_p * lap + ts * feedback
    return float(np.max(np.abs(np.linalg.eigvals(jac))))
