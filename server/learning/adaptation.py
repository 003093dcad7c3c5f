"""Policy adaptation in embedding space (paper Sec. 3.3): gradient ascent on z_pi (Eq. 8),
PDVF's closed-form optimum of the quadratic value, and pandr-c's conservative ascent
(the ensemble's lower confidence bound, inside a trust region around the starts).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from server.learning.encoders import Encoder, PolicyDecoder
from server.learning.value import NeuralValue, QuadraticValue, ValueEnsemble


class Objective:
    """z_pi (S, d) -> (S,) predicted value per start; `value_and_grad` gives both at once.

    The default gradient is one autograd.grad call for the whole batch: the starts are
    independent, so the gradient of the sum over starts is each start's own gradient.
    """

    def __init__(self, function: Callable[[torch.Tensor], torch.Tensor]):
        self.function = function

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.function(z)

    def value_and_grad(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            z = z.detach().requires_grad_(True)
            values = self.function(z)
            (gradient,) = torch.autograd.grad(values.sum(), z)
        return values.detach(), gradient


class NeuralObjective(Objective):
    """Mean over initial states of the neural V, its [s, z_e] part of the first layer
    computed once. The gradient is the ReLU MLP's exact backward pass written out (equal
    to autograd's, see tests): 3-5x faster than autograd for 100 small steps.

    At these sizes a step costs torch's per-call overhead, not arithmetic, so the S starts
    x N states are laid out as rows of N * H and the mean over states is folded into
    tiled weights: a step is five matrix products and four elementwise calls, whatever N."""

    def __init__(self, value: NeuralValue, initial_states: torch.Tensor, z_e: torch.Tensor):
        first, hidden, last = (cast(nn.Linear, value.net[i]) for i in (0, 2, 4))
        with torch.no_grad():
            context = value.context_part(initial_states, z_e)  # (N, H1)
            states = context.shape[0]
            policy_weight = first.weight[:, value.obs_dim + value.env_dim :]  # (H1, d)
            self.states = states
            self.context = context.reshape(1, -1)  # (1, N * H1): state n in block n
            self.policy_weight_t = policy_weight.T.repeat(1, states)  # (d, N * H1)
            self.policy_weight_mean = policy_weight.repeat(states, 1) / states  # (N * H1, d)
            self.hidden_weight = hidden.weight.detach().contiguous()  # (H2, H1)
            self.hidden_weight_t = self.hidden_weight.T.contiguous()
            self.hidden_bias = hidden.bias.detach()
            self.last_weight = last.weight.detach().reshape(-1)  # (H2,)
            self.last_weight_mean = self.last_weight.repeat(states) / states  # (N * H2,)
            self.last_bias = last.bias.detach()
        super().__init__(lambda z: self._forward(z)[0])

    def _forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """values (S,), h1 (S * N, H1) and h2 (S * N, H2) of the starts z (S, d)."""
        starts = z.shape[0]
        h1 = torch.addmm(self.context, z, self.policy_weight_t).relu_()  # (S, N * H1)
        h1 = h1.view(starts * self.states, -1)
        h2 = torch.addmm(self.hidden_bias, h1, self.hidden_weight_t).relu_()
        values = torch.addmv(self.last_bias, h2.view(starts, -1), self.last_weight_mean)
        return values, h1, h2

    def value_and_grad(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            values, h1, h2 = self._forward(z)
            grad_h2 = _relu_backward(self.last_weight.expand_as(h2), h2)  # (S * N, H2)
            grad_h1 = _relu_backward(grad_h2 @ self.hidden_weight, h1)  # (S * N, H1)
            gradient = grad_h1.view(z.shape[0], -1) @ self.policy_weight_mean
        return values, gradient


def _relu_backward(grad: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
    """grad where the ReLU's output is positive, else 0 (one fused call)."""
    masked: torch.Tensor = torch.ops.aten.threshold_backward(grad, output, 0)
    return masked


class QuadraticObjective(Objective):
    """z^T A z with A averaged over the initial states; gradient 2 A z (A symmetric)."""

    def __init__(self, value: QuadraticValue, initial_states: torch.Tensor, z_e: torch.Tensor):
        with torch.no_grad():
            self.matrix = value.matrix(initial_states, z_e).mean(dim=0)
        super().__init__(lambda z: ((z @ self.matrix) * z).sum(dim=-1))

    def value_and_grad(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            projected = z @ self.matrix
            return (projected * z).sum(dim=-1), 2 * projected


class EnsembleObjective(Objective):
    """The lower confidence bound mean_e V_e - kappa * std_e V_e over an ensemble's heads
    (population std), each head a NeuralObjective; kappa 0 is the heads' mean.

    d std / dz = mean_e (V_e - mean) dV_e/dz / std, so the gradient costs one backward
    pass per head."""

    def __init__(self, heads: list[NeuralObjective], kappa: float):
        self.heads, self.kappa = heads, kappa
        super().__init__(lambda z: self._bound(self.spread(z)))

    def spread(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean (S,), std (S,)) of the heads' values at z (S, d)."""
        with torch.no_grad():
            values = torch.stack([head(z) for head in self.heads])
        return values.mean(dim=0), values.std(dim=0, unbiased=False)

    def _bound(self, spread: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        mean, std = spread
        return mean - self.kappa * std

    def value_and_grad(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        pairs = [head.value_and_grad(z) for head in self.heads]
        values = torch.stack([v for v, _ in pairs])  # (E, S)
        grads = torch.stack([g for _, g in pairs])  # (E, S, d)
        mean = values.mean(dim=0)
        deviation = values - mean
        std = deviation.pow(2).mean(dim=0).sqrt()
        grad_std = (deviation[..., None] * grads).mean(dim=0) / std.clamp_min(1e-8)[:, None]
        return mean - self.kappa * std, grads.mean(dim=0) - self.kappa * grad_std


def paired_gain(
    objective: Objective, z: torch.Tensor, baseline: torch.Tensor
) -> tuple[float, float]:
    """How much z (d,) is predicted to beat baseline (d,): the mean and population std over
    the value heads of V_e(z) - V_e(baseline), each the mean over the objective's initial
    states. Paired per head, a bias the heads share cancels; one value has std 0."""
    both = torch.stack([z, baseline])
    with torch.no_grad():
        if isinstance(objective, EnsembleObjective):
            values = torch.stack([head(both) for head in objective.heads])  # (E, 2)
        else:
            values = objective(both)[None]
    difference = values[:, 0] - values[:, 1]
    return float(difference.mean()), float(difference.std(unbiased=False))


@dataclass(frozen=True)
class TrustRegion:
    """||(z - center) / scale|| <= radius for each start's own center: an ellipsoid in the
    metric of the training policy embeddings (scale: the per-dimension std of the
    collectors' centroids), so radius 1 is about one collector-to-collector spread."""

    centers: torch.Tensor  # (S, d)
    scale: torch.Tensor  # (d,)
    radius: float

    @classmethod
    def around(
        cls, starts: torch.Tensor, policy_embeddings: torch.Tensor, radius: float
    ) -> TrustRegion:
        spread = policy_embeddings.std(dim=0) if policy_embeddings.shape[0] > 1 else None
        scale = torch.ones(starts.shape[1]) if spread is None else spread.clamp_min(1e-3)
        return cls(centers=starts.detach().clone(), scale=scale, radius=radius)

    def distance(self, z: torch.Tensor) -> torch.Tensor:
        """(S,) each row's distance from its center in the region's metric."""
        distance: torch.Tensor = ((z - self.centers) / self.scale).norm(dim=-1)
        return distance

    def project(self, z: torch.Tensor) -> torch.Tensor:
        """The nearest point of the region (in its metric) for each row of z (S, d)."""
        offset = (z - self.centers) / self.scale
        norm = offset.norm(dim=-1, keepdim=True)
        shrink = torch.where(norm > self.radius, self.radius / norm.clamp_min(1e-12), 1.0)
        return self.centers + offset * shrink * self.scale


@dataclass(frozen=True)
class AscentTrace:
    """Every iterate of a batched ascent: iterates (steps + 1, S, d), values (steps + 1, S)
    the objective (mean V over the initial states) at each iterate."""

    iterates: torch.Tensor
    values: torch.Tensor

    def best(self) -> tuple[int, int]:
        """(step, start) of the highest predicted value over the whole trajectory."""
        flat = int(torch.argmax(self.values))
        return divmod(flat, self.values.shape[1])


def value_objective(
    value: NeuralValue | QuadraticValue | ValueEnsemble,
    initial_states: torch.Tensor,
    z_e: torch.Tensor,
    kappa: float = 0.0,
) -> Objective:
    """z_pi (S, d) -> (S,) mean over initial states (N, obs) of V(s, z_e, z_pi); everything
    that does not depend on z_pi is computed once here. An ensemble gives its lower
    confidence bound mean - kappa * std over heads."""
    if isinstance(value, QuadraticValue):
        return QuadraticObjective(value, initial_states, z_e)
    if isinstance(value, ValueEnsemble):
        heads = [
            NeuralObjective(cast(NeuralValue, head), initial_states, z_e) for head in value.heads
        ]
        return EnsembleObjective(heads, kappa)
    return NeuralObjective(value, initial_states, z_e)


def gradient_ascent(
    objective: Objective,
    z_init: torch.Tensor,
    steps: int,
    lr: float,
    region: TrustRegion | None = None,
) -> AscentTrace:
    """Eq. 8, z <- z + lr * grad_z V(s, z_e, z), for S starts at once (z_init (S, d)).

    V is the mean over the given initial states (so lr means the same for one state or
    many). No renormalisation of z, as in the paper. With a trust region every iterate is
    projected back into it (projected gradient ascent).
    """
    z = z_init.detach().clone()
    iterates, values = [z], []
    for _ in range(steps):
        value, gradient = objective.value_and_grad(z)
        values.append(value)
        z = torch.add(z, gradient, alpha=lr)
        if region is not None:
            z = region.project(z)
        iterates.append(z)
    values.append(objective(z))
    return AscentTrace(iterates=torch.stack(iterates), values=torch.stack(values))


def simplex_projection(w: torch.Tensor) -> torch.Tensor:
    """Each row of w (S, M) projected onto the probability simplex (Euclidean; the sort
    algorithm of Duchi et al., 2008, "Efficient projections onto the l1-ball")."""
    sorted_w, _ = torch.sort(w, dim=-1, descending=True)
    cumulative = sorted_w.cumsum(dim=-1) - 1.0
    index = torch.arange(1, w.shape[-1] + 1, dtype=w.dtype)
    support = (sorted_w - cumulative / index) > 0
    count = support.sum(dim=-1, keepdim=True).clamp_min(1)
    threshold = cumulative.gather(-1, count - 1) / count.to(w.dtype)
    return (w - threshold).clamp_min(0.0)


@dataclass(frozen=True)
class MixtureTrace(AscentTrace):
    """Mixture ascent: the embeddings and values of an AscentTrace, and the weights
    (steps + 1, S, M) over the M vertices that give them."""

    weights: torch.Tensor = torch.empty(0)


class EncodedMixture:
    """Where the policy encoder would put the mixture of weights w (S, M) of M collectors
    (ours). Interpolating the centroids (w @ Z) ignores that phi_pi is not linear in the
    actions; here the members' decoded actions at a fixed sample of their training states,
    mixed with w, are encoded, and the encoder's nonlinearity is added to the interpolation:

        z(w) = w @ Z + E(sum_k w_k a_k) - sum_k w_k E(a_k),

    E(a) the mean of phi_pi over the segments (states, a). At a vertex (w = e_k) the two
    last terms cancel, so z is collector k's centroid exactly. Differentiable in w."""

    def __init__(
        self,
        vertices: torch.Tensor,
        states: torch.Tensor,
        mask: torch.Tensor,
        encoder: Encoder,
        decoder: PolicyDecoder,
    ):
        """vertices (M, d); states (B, K, obs) and mask (B, K): segments of the members'
        training episodes; the decoder gives each member's actions there."""
        self.vertices, self.states, self.mask, self.encoder = vertices, states, mask, encoder
        with torch.no_grad():
            self.actions = torch.stack(
                [decoder(states, vertex.view(1, 1, -1)) for vertex in vertices]
            )  # (M, B, K, act)
            self.member_codes = torch.stack([self.encode(a) for a in self.actions])  # (M, d)

    def encode(self, actions: torch.Tensor) -> torch.Tensor:
        """(..., B, K, act) -> (..., d): phi_pi of (states, actions), mean over the
        segments weighted by their valid steps."""
        lead = actions.shape[:-3]
        batch, steps = self.states.shape[:2]
        states = self.states.expand(*lead, *self.states.shape)
        features = torch.cat([states, actions], dim=-1).reshape(
            -1, steps, states.shape[-1] + actions.shape[-1]
        )
        mask = self.mask.expand(*lead, batch, steps).reshape(-1, steps)
        codes: torch.Tensor = self.encoder(features, mask).view(*lead, batch, -1)
        weights = self.mask.sum(dim=1).to(codes.dtype)
        return (codes * weights[:, None]).sum(dim=-2) / weights.sum().clamp_min(1.0)

    def __call__(self, w: torch.Tensor) -> torch.Tensor:
        mixed = torch.einsum("sm,mbka->sbka", w, self.actions)
        return w @ self.vertices + self.encode(mixed) - w @ self.member_codes


def mixture_ascent(
    objective: Objective,
    vertices: torch.Tensor,
    steps: int,
    lr: float,
    embedding: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> MixtureTrace:
    """Eq. 8 restricted to the convex hull of M collectors' embeddings (vertices (M, d)):
    z = w @ vertices with w on the simplex, one start at each vertex (w = e_k), projected
    gradient ascent on w. The policy at w acts as the w-weighted mean of the collectors'
    own actions (client/mixture.py), so no decoder enters and step 0 is the collector
    itself. Each step moves w by at most lr in its largest coordinate (the gradient is
    divided by its max-norm), so lr is in weight units whatever the value's scale.
    `embedding` (e.g. an EncodedMixture) maps w to z instead of w @ vertices; the chain
    rule through it is autograd's."""
    embed = embedding if embedding is not None else (lambda weights: weights @ vertices)
    w = torch.eye(vertices.shape[0], dtype=vertices.dtype)
    weights, iterates, values = [w], [], []
    for _ in range(steps):
        z, value, grad_w = _embedded_value_and_weight_grad(objective, embed, w)
        iterates.append(z)
        values.append(value)
        scale = grad_w.abs().amax(dim=-1, keepdim=True).clamp_min(1e-12)
        w = simplex_projection(w + lr * grad_w / scale)
        weights.append(w)
    with torch.no_grad():
        iterates.append(embed(w))
    values.append(objective(iterates[-1]))
    return MixtureTrace(
        iterates=torch.stack(iterates), values=torch.stack(values), weights=torch.stack(weights)
    )


def _embedded_value_and_weight_grad(
    objective: Objective, embed: Callable[[torch.Tensor], torch.Tensor], w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """z = embed(w), the objective there and its gradient in w: dV/dz pulled back through
    embed (a vector-Jacobian product), embed evaluated once."""
    with torch.enable_grad():
        w = w.detach().requires_grad_(True)
        z = embed(w)
        value, grad_z = objective.value_and_grad(z.detach())
        (grad_w,) = torch.autograd.grad(z, w, grad_outputs=grad_z)
    return z.detach(), value, grad_w


def quadratic_optimum(
    value: QuadraticValue,
    initial_states: torch.Tensor,
    z_e: torch.Tensor,
    policy_embeddings: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """PDVF's closed form: the unit top eigenvector u1 of A averaged over the initial
    states; returns candidates (2, d) = [+u1, -u1] and their values (2,).

    V is even in z (V(u) = V(-u)), so the model cannot choose between them and eigh's sign
    is arbitrary. With the training policy embeddings given, the sign with data support
    comes first: the one nearer to its nearest collector embedding (ties keep +u1 first).
    PDVF's online protocol rolls both out and keeps the better.
    """
    with torch.no_grad():
        mean_matrix = value.matrix(initial_states, z_e).mean(dim=0)
        eigenvalues, eigenvectors = torch.linalg.eigh(mean_matrix.double())
        top = eigenvectors[:, -1].float()
        candidates = torch.stack([top, -top])
        values = ((top @ mean_matrix) * top).sum().repeat(2)  # exactly equal: V(u) = V(-u)
        if policy_embeddings is not None and policy_embeddings.shape[0] > 0:
            support = torch.cdist(candidates, policy_embeddings.float()).min(dim=1).values
            order = torch.argsort(support, stable=True)
        else:
            order = torch.arange(2)
    return candidates[order], values[order]


def initial_embeddings(
    init: str,
    starts: int,
    generator: torch.Generator,
    policy_embeddings: torch.Tensor,
    given: torch.Tensor | None = None,
) -> torch.Tensor:
    """Starting points (starts, d) for gradient ascent.

    - "random": seeded normal with the per-dimension mean and std of the training
      collectors' embeddings (policy_embeddings (O, d)), so starts lie where V was fitted;
    - "policies": the collectors' embeddings, cycled to `starts` rows;
    - "given": the rows of `given`.
    """
    if init == "random":
        mean = policy_embeddings.mean(dim=0)
        spread = policy_embeddings.std(dim=0) if policy_embeddings.shape[0] > 1 else None
        spread = torch.ones_like(mean) if spread is None else spread.clamp_min(1e-3)
        noise = torch.randn(starts, mean.shape[0], generator=generator)
        return mean + spread * noise
    if init == "policies":
        rows = torch.arange(starts) % policy_embeddings.shape[0]
        return policy_embeddings[rows].clone()
    if init == "given":
        if given is None or given.ndim != 2:
            raise ValueError("adaptation: init 'given' needs a (starts, d) tensor of embeddings")
        return given.clone()
    raise ValueError(f"adaptation: unknown init {init!r} (known: random, policies, given)")
