"""The tune stage's search space: which values each of alpha, beta, D, h, FFE, b, k and the learning rate
may take, every key drawn from what the earlier keys allow so that each trial builds a model."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from stbeamsnet.errors import ConfigError
from stbeamsnet.model.network import ModelConfig, check_config, n_patches

KEYS = ("alpha", "beta", "D", "h", "ffe", "b", "k", "lr")  # the order in which a trial draws them
RANGES = ("alpha", "beta", "b", "k", "lr")  # [low, high]; the others list choices


@dataclass(frozen=True)
class SpaceConfig:
    """Where each key is searched; a key set to null keeps its model.* (train.lr) value."""

    alpha: tuple[int, ...] | None = (1, 3)  # [low, high], capped to the DVL branch's patches
    beta: tuple[int, ...] | None = (1, 2)  # [low, high], capped at the trial's alpha
    D: tuple[int, ...] | None = (32, 64, 128)  # choices
    h: tuple[int, ...] | None = (2, 4, 8)  # choices; only divisors of the trial's D are drawn
    ffe: tuple[int, ...] | None = (64, 128, 256)  # choices
    b: tuple[int, ...] | None = (1, 3)  # [low, high]
    k: tuple[int, ...] | None = (1, 4)  # [low, high]
    lr: tuple[float, ...] | None = (3e-4, 3e-3)  # [low, high], log-uniform


def alpha_bounds(space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int) -> tuple[int, int]:
    """Return the alpha range every trial may draw: fits both branches and leaves room for beta."""
    cap = min(n_patches(imu_len, base.gamma), n_patches(dvl_len, base.dvl_gamma))
    beta_low = space.beta[0] if space.beta else base.beta
    low, high = space.alpha if space.alpha else (base.alpha, base.alpha)
    return max(low, beta_low), min(high, cap)


def _h_name(space: SpaceConfig, D: int) -> str:
    # Optuna keeps one set of choices per parameter name, so h gets a name per D only when the
    # divisors differ between the D choices (never for powers of two).
    subsets = {tuple(h for h in space.h if d % h == 0) for d in (space.D or ())}
    return "h" if len(subsets) <= 1 else f"h|D={D}"


def check_space(space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int) -> None:
    """Return None when every draw of `space` builds a model; raise ConfigError naming the key."""
    values = asdict(space)
    if all(v is None for v in values.values()):
        raise ConfigError(f"tune.space: empty; give a range or choices for at least one of {', '.join(KEYS)}")
    for key, v in values.items():
        if v is None:
            continue
        if not v:
            raise ConfigError(f"tune.space.{key}: empty list")
        if key in RANGES and (len(v) != 2 or v[0] > v[1]):
            raise ConfigError(f"tune.space.{key}: expected [low, high] with low <= high, got {list(v)}")
        if min(v) <= 0:
            raise ConfigError(f"tune.space.{key}: values must be positive, got {list(v)}")
    low, high = alpha_bounds(space, base, imu_len, dvl_len)
    beta_low = space.beta[0] if space.beta else base.beta
    if space.alpha is None and beta_low > base.alpha:
        raise ConfigError(f"tune.space.beta: starts at {beta_low}, above model.alpha={base.alpha}")
    if low > high:
        cap = min(n_patches(imu_len, base.gamma), n_patches(dvl_len, base.dvl_gamma))
        raise ConfigError(
            f"tune.space.alpha: no kernel fits: the DVL branch has {cap} patches ({dvl_len} vectors, "
            f"model.dvl_gamma={base.dvl_gamma}) and beta starts at {beta_low}"
        )
    heads = space.h or (base.h,)
    for D in space.D or (base.D,):
        if not any(D % h == 0 for h in heads):
            raise ConfigError(f"tune.space.h: no choice in {list(heads)} divides model.D={D}")
    # One valid draw checks the keys the space leaves fixed (gamma, ...).
    D = (space.D or (base.D,))[0]
    first = {"alpha": low, "beta": beta_low, "D": D, "h": next(h for h in heads if D % h == 0)}
    first.update({k: getattr(space, k)[0] for k in ("ffe", "b", "k") if getattr(space, k)})
    check_config(replace(base, **first), imu_len, dvl_len)


def suggest(
    trial, space: SpaceConfig, base: ModelConfig, base_lr: float, imu_len: int, dvl_len: int
) -> tuple[ModelConfig, float]:
    """Return the trial's model and learning rate, each key drawn from what the earlier keys allow."""
    a_low, a_high = alpha_bounds(space, base, imu_len, dvl_len)
    alpha = trial.suggest_int("alpha", a_low, a_high) if space.alpha else base.alpha
    beta = trial.suggest_int("beta", space.beta[0], min(space.beta[1], alpha)) if space.beta else base.beta
    D = trial.suggest_categorical("D", list(space.D)) if space.D else base.D
    h = trial.suggest_categorical(_h_name(space, D), [h for h in space.h if D % h == 0]) if space.h else base.h
    ffe = trial.suggest_categorical("ffe", list(space.ffe)) if space.ffe else base.ffe
    b = trial.suggest_int("b", *space.b) if space.b else base.b
    k = trial.suggest_int("k", *space.k) if space.k else base.k
    lr = trial.suggest_float("lr", *space.lr, log=True) if space.lr else base_lr
    model = replace(base, alpha=alpha, beta=beta, D=D, h=h, ffe=ffe, b=b, k=k)
    check_config(model, imu_len, dvl_len)
    return model, lr


def view_distributions(space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int) -> dict:
    """Return one fixed distribution per searched key (the study's own ranges depend on earlier draws)."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    out = {}
    for key in KEYS:
        v = getattr(space, key)
        if v is None:
            continue
        if key == "lr":
            out[key] = FloatDistribution(v[0], v[1], log=True)
        elif key == "alpha":
            out[key] = IntDistribution(*alpha_bounds(space, base, imu_len, dvl_len))
        elif key in RANGES:
            out[key] = IntDistribution(v[0], v[1])
        else:
            out[key] = CategoricalDistribution(list(v))
    return out
