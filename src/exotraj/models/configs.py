"""Typed, frozen, validated configurations of the predictors (one dataclass per family)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from exotraj.errors import ConfigError


def _pos_int(obj, *names):
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive integer, got {v!r}")


def _unit(obj, *names):
    for n in names:
        v = getattr(obj, n)
        if not (0.0 <= float(v) < 1.0):
            raise ConfigError(f"{type(obj).__name__}.{n} must be in [0, 1), got {v!r}")


class _Cfg:
    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"{cls.__name__}: unknown option(s) {unknown}; known: {sorted(known)}")
        return cls(**d)


@dataclass(frozen=True)
class FlowConfig(_Cfg):
    """The paper's encoder-decoder flow network (SPEC section 2) and its flow options.

    ``t_in``: ``"encoder"`` (paper Eq. 10: t added to the observation tokens, the encoder is
    recomputed at every Euler step and for both loss terms) or ``"decoder"`` (t added to the
    trajectory tokens; the encoder runs once per prediction / training step).
    ``patch``: observation steps per encoder token (1 = the paper's per-step tokens).
    ``traj_patch``: trajectory steps per decoder token (1 = the paper's T_p tokens; must divide T_p).
    ``alpha``: weight of the one-step term (0 = plain flow matching).
    ``nfe``: default number of Euler steps at inference.
    ``t_loc``, ``t_scale``: logit-normal t sampling, sigmoid(N(t_loc, t_scale^2)).
    """

    d_model: int = 64
    n_heads: int = 4
    enc_layers: int = 2
    dec_layers: int = 2
    d_ff: int = 128
    dropout: float = 0.0
    patch: int = 10
    t_in: str = "decoder"
    alpha: float = 1.0
    nfe: int = 1
    t_loc: float = 0.0
    t_scale: float = 1.0
    traj_patch: int = 1

    def __post_init__(self):
        _pos_int(self, "d_model", "n_heads", "enc_layers", "dec_layers", "d_ff", "patch", "nfe", "traj_patch")
        _unit(self, "dropout")
        if self.d_model % self.n_heads:
            raise ConfigError(f"FlowConfig.d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")
        if self.t_in not in ("encoder", "decoder"):
            raise ConfigError(f"FlowConfig.t_in must be 'encoder' or 'decoder', got {self.t_in!r}")
        if not float(self.alpha) >= 0:
            raise ConfigError(f"FlowConfig.alpha must be >= 0, got {self.alpha!r}")
        if not float(self.t_scale) > 0:
            raise ConfigError(f"FlowConfig.t_scale must be > 0, got {self.t_scale!r}")


@dataclass(frozen=True)
class TransformerConfig(_Cfg):
    """Transformer regressor: the same encoder, and a decoder over T_p learned query tokens."""

    d_model: int = 64
    n_heads: int = 4
    enc_layers: int = 2
    dec_layers: int = 2
    d_ff: int = 128
    dropout: float = 0.0
    patch: int = 10

    def __post_init__(self):
        _pos_int(self, "d_model", "n_heads", "enc_layers", "dec_layers", "d_ff", "patch")
        _unit(self, "dropout")
        if self.d_model % self.n_heads:
            raise ConfigError(f"TransformerConfig.d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")


@dataclass(frozen=True)
class LSTMConfig(_Cfg):
    """LSTM regressor: patch embedding, stacked LSTM, last state -> MLP -> T_p x 4."""

    hidden: int = 128
    layers: int = 2
    dropout: float = 0.0
    patch: int = 5
    head_hidden: int = 256

    def __post_init__(self):
        _pos_int(self, "hidden", "layers", "patch", "head_hidden")
        _unit(self, "dropout")


@dataclass(frozen=True)
class TCNConfig(_Cfg):
    """TCN regressor: causal dilated residual conv blocks (dilations 1, 2, 4, ...) over patches."""

    channels: int = 64
    levels: int = 5
    kernel: int = 3
    dropout: float = 0.0
    patch: int = 5
    head_hidden: int = 256

    def __post_init__(self):
        _pos_int(self, "channels", "levels", "kernel", "patch", "head_hidden")
        _unit(self, "dropout")
        if self.kernel < 2:
            raise ConfigError(f"TCNConfig.kernel must be >= 2, got {self.kernel}")
