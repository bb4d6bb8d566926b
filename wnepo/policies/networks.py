"""The policy network π_θ(u|x) = N(μ(x), Σ(x)) of Eq. 5 and the critic V(x), as TorchRL modules.

One actor class, :class:`GaussianActor`, serves PPO, WE-PPO and (later) the imitation phase of GPS and
WNEPO:

* the mean μ(x) is a linear output in normalised action units (no tanh), and actions are clamped to the
  action box [-1, 1] (:class:`~wnepo.policies.distributions.ClampedNormal`), so imitation can regress the
  mean on a controller's actions and the deterministic action is ``clamp(μ(x))``;
* the standard deviation comes from its own head on the shared hidden layers, ``σ(x) = exp(W h(x) + b)``,
  state-dependent as in Eq. 5; :meth:`GaussianActor.set_state_independent_std` zeroes ``W`` and sets ``b``
  so that σ is a given state-independent value, as Eq. 24 prescribes after an imitation step (the
  head starts that way, at ``init_std``);
* the log-probability is written under ``"action_log_prob"`` (named explicitly, whatever
  ``composite_lp_aggregate`` says);
* an optional :class:`~wnepo.policies.normalization.ObservationNormalizer` runs first, so the statistics
  are part of the module and of its ``state_dict``.

§4.1.2 gives "two hidden layers, with 300 and 400 nodes". We read it as the layer widths in order,
``hidden_sizes=(300, 400)`` for both networks (the paper's text); MathWorks' biped example uses 400 then
300, ``hidden_sizes=[400, 300]`` in the config.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> actor = GaussianActor(29, 6)
    >>> td = actor(TensorDict({"observation": torch.zeros(4, 29)}, batch_size=[4]))
    >>> td["action"].shape, td["action_log_prob"].shape
    (torch.Size([4, 6]), torch.Size([4]))
    >>> actor.set_state_independent_std(torch.full((6,), 0.3))
    >>> torch.allclose(actor.std(torch.randn(2, 29)), torch.tensor(0.3))
    True
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, interaction_type
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator

from wnepo.policies.distributions import ClampedNormal
from wnepo.policies.normalization import ObservationNormalizer

#: The key of the behaviour log-probability of every policy in the project.
LOG_PROB_KEY = "action_log_prob"

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


def _activation(name: str) -> type[nn.Module]:
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"activation={name!r} is unknown; valid: {', '.join(ACTIVATIONS)}") from None


def hidden_layers(in_dim: int, hidden_sizes: Sequence[int], activation: str) -> nn.Sequential:
    """``Linear -> activation`` for each width, orthogonally initialised with gain √2 and zero bias."""
    if len(hidden_sizes) == 0 or any(int(h) <= 0 for h in hidden_sizes):
        raise ValueError(f"hidden_sizes must be a non-empty list of positive widths, got {list(hidden_sizes)}")
    layers: list[nn.Module] = []
    act = _activation(activation)
    for width in hidden_sizes:
        linear = nn.Linear(in_dim, int(width))
        nn.init.orthogonal_(linear.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(linear.bias)
        layers += [linear, act()]
        in_dim = int(width)
    return nn.Sequential(*layers)


class GaussianPolicyNet(nn.Module):
    """``x -> (μ(x), σ(x))``: shared hidden layers, a mean head and a log-std head.

    Args:
        obs_dim: observation size dX.
        action_dim: action size dU.
        hidden_sizes: widths of the hidden layers.
        activation: ``"tanh"``, ``"relu"`` or ``"elu"``.
        init_std: σ at initialisation (state-independent until training moves the head's weights).
        min_std: lower bound on σ (the log-std is clamped).
        max_std: upper bound on σ.
        normalizer: applied to the observation first; ``None`` for none.
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: Sequence[int] = (300, 400),
                 activation: str = "tanh", init_std: float = 0.6, min_std: float = 1e-4, max_std: float = 5.0,
                 normalizer: ObservationNormalizer | None = None):
        super().__init__()
        if not 0 < min_std < max_std:
            raise ValueError(f"need 0 < min_std < max_std, got min_std={min_std}, max_std={max_std}")
        self.normalizer = normalizer if normalizer is not None else nn.Identity()
        self.hidden = hidden_layers(obs_dim, hidden_sizes, activation)
        width = int(hidden_sizes[-1])
        self.mean_head = nn.Linear(width, action_dim)
        nn.init.orthogonal_(self.mean_head.weight, gain=0.01)
        nn.init.zeros_(self.mean_head.bias)
        self.log_std_head = nn.Linear(width, action_dim)
        self.log_min_std = math.log(min_std)
        self.log_max_std = math.log(max_std)
        self.set_state_independent_std(torch.full((action_dim,), float(init_std)))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(*, dX) -> (μ (*, dU), σ (*, dU))``."""
        features = self.hidden(self.normalizer(observation))
        log_std = self.log_std_head(features).clamp(self.log_min_std, self.log_max_std)
        return self.mean_head(features), log_std.exp()

    @torch.no_grad()
    def set_state_independent_std(self, std: torch.Tensor) -> None:
        """Make σ(x) = ``std`` for every x: zero the log-std head's weights, set its bias to ``log std``.

        Args:
            std: ``(dU,)`` standard deviations, or a ``(dU, dU)`` covariance Σ (Eq. 24), of which the
                diagonal is used (the head is diagonal; the off-diagonal terms are dropped).

        Raises:
            ValueError: wrong shape, or a value outside ``[min_std, max_std]``.
        """
        std = torch.as_tensor(std, dtype=self.log_std_head.bias.dtype)
        dU = self.log_std_head.out_features
        if std.shape == (dU, dU):
            std = torch.diagonal(std).clamp_min(0.0).sqrt()
        if std.shape != (dU,):
            raise ValueError(f"std must have shape ({dU},) or a covariance ({dU}, {dU}), got {tuple(std.shape)}")
        log_std = std.log()
        tol = 1e-6
        if not bool(((log_std >= self.log_min_std - tol) & (log_std <= self.log_max_std + tol)).all()):
            raise ValueError(f"std must lie in [{math.exp(self.log_min_std):g}, {math.exp(self.log_max_std):g}], "
                             f"got {std.tolist()}")
        self.log_std_head.weight.zero_()
        self.log_std_head.bias.copy_(log_std)


class GaussianActor(ProbabilisticActor):
    """π_θ(u|x) (Eq. 5) as a TorchRL ``ProbabilisticActor``: reads ``"observation"``, writes ``"loc"``,
    ``"scale"``, ``"action"`` (clamped to [-1, 1]) and ``"action_log_prob"``.

    Under ``ExplorationType.DETERMINISTIC`` the action is ``clamp(μ(x))``; otherwise a sample. See
    :class:`GaussianPolicyNet` for the arguments.

    Args:
        obs_dim: observation size dX.
        action_dim: action size dU.
        action_spec: the env's action spec (optional; attached to the actor).
        observation_key: the key the network reads.
        **net_kwargs: :class:`GaussianPolicyNet` options (``hidden_sizes``, ``activation``, ``init_std``,
            ``min_std``, ``max_std``, ``normalizer``).
    """

    def __init__(self, obs_dim: int, action_dim: int, *, action_spec=None, observation_key="observation",
                 **net_kwargs):
        net = GaussianPolicyNet(obs_dim, action_dim, **net_kwargs)
        module = TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"])
        super().__init__(module, in_keys=["loc", "scale"], out_keys=["action"], spec=action_spec,
                         distribution_class=ClampedNormal, distribution_kwargs={"low": -1.0, "high": 1.0},
                         return_log_prob=True, log_prob_key=LOG_PROB_KEY,
                         default_interaction_type=InteractionType.RANDOM)
        self._observation_key = observation_key

    def forward(self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None,
                **kwargs) -> TensorDictBase:
        """Write ``loc``, ``scale``, ``action`` and ``action_log_prob`` ``(*batch, ·)`` for ``observation``.

        Same result as the generic ``ProbabilisticActor`` path, computed directly: on the biped the generic
        path cost about as much per step as the network itself, and collection calls this once per step.
        """
        if tensordict_out is None:
            tensordict_out = tensordict
        loc, scale = self.net(tensordict.get(self._observation_key))
        dist = ClampedNormal(loc, scale)
        mode = interaction_type() or self.default_interaction_type
        action = dist.rsample() if mode == InteractionType.RANDOM else dist.deterministic_sample
        tensordict_out.set("loc", loc)
        tensordict_out.set("scale", scale)
        tensordict_out.set("action", action)
        tensordict_out.set(LOG_PROB_KEY, dist.log_prob(action))
        return tensordict_out

    @property
    def net(self) -> GaussianPolicyNet:
        """The network ``x -> (μ, σ)``."""
        return self.module[0].module

    def mean(self, observation: torch.Tensor) -> torch.Tensor:
        """μ(x) ``(*, dU)`` (unclamped), e.g. for the imitation loss of Eq. 25."""
        return self.net(observation)[0]

    def std(self, observation: torch.Tensor) -> torch.Tensor:
        """σ(x) ``(*, dU)``."""
        return self.net(observation)[1]

    @property
    def action_dim(self) -> int:
        """dU, the size of an action."""
        return self.net.mean_head.out_features

    def set_state_independent_std(self, std: torch.Tensor) -> None:
        """See :meth:`GaussianPolicyNet.set_state_independent_std` (Eq. 24)."""
        self.net.set_state_independent_std(std)


class ValueNet(nn.Module):
    """V(x): hidden layers and a scalar output, ``(*, dX) -> (*, 1)``."""

    def __init__(self, obs_dim: int, hidden_sizes: Sequence[int] = (300, 400), activation: str = "tanh",
                 normalizer: ObservationNormalizer | None = None):
        super().__init__()
        self.normalizer = normalizer if normalizer is not None else nn.Identity()
        self.hidden = hidden_layers(obs_dim, hidden_sizes, activation)
        self.value_head = nn.Linear(int(hidden_sizes[-1]), 1)
        nn.init.orthogonal_(self.value_head.weight, gain=1.0)
        nn.init.zeros_(self.value_head.bias)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.value_head(self.hidden(self.normalizer(observation)))


def make_critic(obs_dim: int, *, hidden_sizes: Sequence[int] = (300, 400), activation: str = "tanh",
                normalizer: ObservationNormalizer | None = None,
                observation_key="observation") -> ValueOperator:
    """The critic as a TorchRL ``ValueOperator``: reads ``"observation"``, writes ``"state_value"`` ``(*, 1)``."""
    return ValueOperator(ValueNet(obs_dim, hidden_sizes, activation, normalizer), in_keys=[observation_key])
