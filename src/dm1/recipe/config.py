"""``Recipe``: one configuration of the paper's experiments, composed of the parts each stage reads.

- :class:`DataConfig`: the demonstrations and how they are cut into (observation, chunk) pairs;
- :class:`~dm1.nn.VelocityNetConfig`: the velocity network (the ``net`` of the policy's spec);
- :class:`ObjectiveConfig`: the objective (``objective``, a key of ``dm1.losses.OBJECTIVES``), its options and its dispersion;
- :class:`~dm1.train.TrainConfig`: optimisation, EMA, training seed and kept checkpoints (the object the
  :class:`~dm1.train.Trainer` takes);
- :class:`EvalConfig`: the NFE evaluated, the actions executed per chunk, episodes, evaluation seed,
  MCAP logs.

Every field name is unique across the parts, so a change can name a field without its part:
``recipe.with_(alpha=0.1, train_steps=5000)`` (what the command line, ``--quick`` and the sweep do), and
:meth:`Recipe.flat` lists them all by name (what a checkpoint stores and ``--resume`` compares). Reading
goes through the part: ``recipe.training.train_steps``.
"""

from __future__ import annotations

from dataclasses import MISSING, Field, asdict, dataclass, field, fields, replace

from dm1.envs.robosuite_import import OBS_MODES
from dm1.eval.seeds import DEFAULT_EVAL_SEED
from dm1.eval.setup import HEARTBEAT_TIMEOUT_S, EvalSetup
from dm1.losses import REGULARIZERS, check_objective_options
from dm1.nn import EMBEDDING_LAYERS, VelocityNetConfig
from dm1.samplers import SAMPLERS
from dm1.tasks import get_task
from dm1.train.config import TrainConfig
from dm1.train.inference_checkpoint import LoadedPolicy
from dm1.utils.checks import check_at_least, check_range
from dm1.utils.dataclass_flags import flag_field

__all__ = [
    "QUICK_IMAGE",
    "QUICK_LOW_DIM",
    "DataConfig",
    "EvalConfig",
    "ObjectiveConfig",
    "Recipe",
    "TrainConfig",
    "VelocityNetConfig",
    "field_named",
]

#: ``--quick`` for low-dim recipes: a 2-core CPU budget of a few minutes
QUICK_LOW_DIM = {"demos": 100, "train_steps": 3000, "eval_episodes": 50, "nfe": (1,)}
#: ``--quick`` for image recipes: tiny, to show the pipeline end to end on CPU
QUICK_IMAGE = {
    "demos": 20,
    "train_steps": 400,
    "batch_size": 32,
    "eval_episodes": 6,
    "nfe": (1,),
    "num_envs": 1,
}


@dataclass(frozen=True)
class DataConfig:
    """Demonstrations: ``demos`` scripted ones of seed ``demo_seed`` (the same data for every training
    seed), the file's ``split`` mask trained on (``None``: every demo); observations ``obs``
    (``"low_dim"``/``"image"`` with ``cameras`` of ``image_size`` pixels) with ``obs_horizon`` frames of
    history; action chunks of ``chunk_len`` steps; ``demo_action_noise``: the scripted expert's
    DART-style noise on the actions it executes (:class:`~dm1.experts.ExpertConfig`, ``0``: none);
    ``obs_noise``: the standard deviation of Gaussian noise
    added to the normalised training observations (:class:`~dm1.data.ObservationNoise`, ``0``: none)."""

    demos: int = flag_field(200, "scripted demonstrations to train on")
    demo_seed: int = flag_field(
        0, "seed of the scripted demonstrations (the same data for every training seed)"
    )
    split: str | None = flag_field(
        None, "train on the data file's split mask (none: every demo)", choices=(None, "train", "valid")
    )
    obs: str = flag_field("low_dim", "observations", choices=OBS_MODES)
    cameras: tuple[str, ...] = flag_field((), "cameras of image observations, e.g. robot0_eye_in_hand")
    image_size: int = flag_field(84, "camera image side in pixels")
    chunk_len: int = flag_field(4, "actions per predicted chunk")
    obs_horizon: int = flag_field(1, "observation frames of history the policy sees")
    obs_noise: float = flag_field(
        0.0, "std of Gaussian noise on the normalised training observations (0: none)"
    )
    demo_action_noise: float = flag_field(
        0.0, "std of the DART-style noise the scripted expert executes its actions with (0: none)"
    )

    def __post_init__(self) -> None:
        check_range("demo_action_noise", self.demo_action_noise, low=0, high=0.5)
        check_range("obs_noise", self.obs_noise, low=0, finite=True)
        if self.obs not in OBS_MODES:
            raise ValueError(f"obs must be one of {list(OBS_MODES)}, got {self.obs!r}")
        if self.split not in (None, "train", "valid"):
            raise ValueError(f"split must be None, 'train' or 'valid', got {self.split!r}")
        check_at_least(self, ("demos", "chunk_len", "obs_horizon", "image_size"))
        check_at_least(self, ("demo_seed",), 0)


@dataclass(frozen=True)
class ObjectiveConfig:
    """``objective``, a key of :data:`dm1.losses.OBJECTIVES` (its objective names the policy's sampler), with
    ``options`` for that objective (e.g. ``{"jvp": "fused"}``; :func:`dm1.losses.objective_options` lists
    them); ``dispersion``, a key of :data:`dm1.losses.REGULARIZERS` or ``None``, weighted by ``alpha``,
    built with ``dispersion_kwargs`` and hooked on ``layers``, computed on ``dispersion_rows`` rows of each
    batch, every ``ceil(B / dispersion_rows)``-th (``None``: all; :class:`~dm1.losses.Dispersion`'s
    ``max_rows``; 64 of 256 costs less and gave equal success on Square, ``docs/results.md``)."""

    objective: str = field(
        default="meanflow", metadata={"flag": None}
    )  # the recipe's identity, not an option
    options: dict = field(
        default_factory=dict,
        metadata={"help": """the objective's options, a JSON object, e.g. '{"jvp": "fused"}'"""},
    )
    dispersion: str | None = flag_field(
        None, "dispersive regularizer (none: no dispersion)", choices=(None, *sorted(REGULARIZERS))
    )
    alpha: float = flag_field(0.5, "dispersion weight")
    dispersion_kwargs: dict = field(
        default_factory=dict, metadata={"help": "the regularizer's arguments, a JSON object"}
    )
    layers: tuple[str, ...] = flag_field(EMBEDDING_LAYERS, "the named layers whose outputs are dispersed")
    dispersion_rows: int | None = flag_field(
        64, "rows of each batch the dispersion is computed on (none: all)"
    )

    def __post_init__(self) -> None:
        check_at_least(self, ("dispersion_rows",), 2)
        check_objective_options(self.objective, self.options)  # also: an unknown objective
        for name, value in self.options.items():
            if not isinstance(value, (str, int, float, bool, type(None), list, tuple)):
                raise ValueError(
                    f"options[{name!r}] must be a plain value (stored in the checkpoint), "
                    f"got {type(value).__name__}"
                )
        if self.dispersion is not None and self.dispersion not in REGULARIZERS:
            raise ValueError(f"unknown dispersion {self.dispersion!r}; choose from {sorted(REGULARIZERS)}")
        check_range("alpha", self.alpha, low=0, finite=True)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation of the EMA policy at each of ``nfe`` (with ``samplers``, one per entry of ``nfe``: the
    sampler of each row, e.g. DDPM at 100 and DDIM at 10 and 1 for a DDPM-trained network; empty: the
    objective's own sampler for every row), executing ``act_steps`` actions of each chunk
    before re-planning (``None``: the whole chunk; stored in the policy's spec, which the evaluation of
    a checkpoint reads), over ``eval_episodes`` episodes (limit
    ``max_episode_steps`` control steps, ``None``: the task's robomimic horizon) in ``num_envs`` envs at
    evaluation seed ``eval_seed`` (default :data:`dm1.eval.DEFAULT_EVAL_SEED`, 100, as ``dm1-eval``'s: none of
    the training seeds, so evaluation scenes are the same for every training seed), MCAP logs of the first ``mcap_episodes`` episodes; with
    ``num_envs > 1``, a worker silent for ``heartbeat_timeout_s`` seconds (stopped, hung) ends the
    evaluation with an error naming it."""

    nfe: tuple[int, ...] = flag_field((1, 2, 5), "numbers of function evaluations to evaluate at")
    samplers: tuple[str, ...] = flag_field(
        (), "the sampler of each --nfe row, e.g. ddpm ddim ddim (empty: the objective's own)"
    )
    act_steps: int | None = flag_field(
        None, "actions of a chunk executed before re-planning (none: the whole chunk)"
    )
    eval_episodes: int = flag_field(50, "episodes per NFE")
    max_episode_steps: int | None = flag_field(
        None, "episode limit in control steps (none: the task's robomimic horizon)"
    )
    num_envs: int = flag_field(2, "parallel evaluation envs (one worker process each)")
    eval_seed: int = flag_field(DEFAULT_EVAL_SEED, "evaluation seed (dm1-eval's default too)")
    mcap_episodes: int = flag_field(2, "episodes of the first NFE logged as MCAP")
    heartbeat_timeout_s: float = flag_field(
        HEARTBEAT_TIMEOUT_S,
        "with --num-envs > 1, end the evaluation when a worker is silent this many seconds",
        flag="--heartbeat-timeout",
    )

    def __post_init__(self) -> None:
        if not self.nfe or any(k < 1 for k in self.nfe):
            raise ValueError(f"nfe must be one or more step counts >= 1, got {self.nfe}")
        if self.samplers and len(self.samplers) != len(self.nfe):
            raise ValueError(
                f"samplers {self.samplers} must name one sampler per nfe row {self.nfe}, or none"
            )
        unknown = sorted(set(self.samplers) - set(SAMPLERS))
        if unknown:
            raise ValueError(f"unknown sampler(s) {unknown} in samplers; choose from {sorted(SAMPLERS)}")
        rows = list(zip(self.samplers or [None] * len(self.nfe), self.nfe, strict=True))
        if len(set(rows)) != len(rows):
            raise ValueError(f"the evaluation rows (sampler, nfe) repeat: {rows}")
        check_at_least(self, ("eval_episodes", "max_episode_steps", "num_envs", "act_steps"))
        check_at_least(self, ("eval_seed", "mcap_episodes"), 0)
        check_range(
            "heartbeat_timeout_s", self.heartbeat_timeout_s, low=0, low_inclusive=False, suffix="seconds"
        )

    def setup(self, loaded: LoadedPolicy) -> EvalSetup:
        """The :class:`~dm1.eval.EvalSetup` of ``loaded`` (its spec's task and observations) with these
        counts, seed and limits, at the first of ``nfe`` (a run evaluates each with ``replace(setup,
        nfe=k)``)."""
        return EvalSetup.for_policy(
            loaded,
            episodes=self.eval_episodes,
            num_envs=self.num_envs,
            nfe=self.nfe[0],
            seed=self.eval_seed,
            max_episode_steps=self.max_episode_steps,
            heartbeat_timeout_s=self.heartbeat_timeout_s,
        )


#: part name -> its class, in the order of :class:`Recipe`
PARTS = {
    "data": DataConfig,
    "policy": VelocityNetConfig,
    "objective": ObjectiveConfig,
    "training": TrainConfig,
    "evaluation": EvalConfig,
}
#: field name -> the part holding it
_PART_OF = {f.name: part for part, cls in PARTS.items() for f in fields(cls)}


def field_named(recipe: Recipe, name: str) -> Field:
    """The :class:`dataclasses.Field` of the part of ``recipe`` that holds ``name``."""
    return next(f for f in fields(getattr(recipe, _PART_OF[name])) if f.name == name)


#: field name -> its default (what a checkpoint written before the field existed ran with)
FIELD_DEFAULTS = {
    f.name: f.default if f.default is not MISSING else f.default_factory()
    for cls in PARTS.values()
    for f in fields(cls)
    if f.default is not MISSING or f.default_factory is not MISSING
}


@dataclass(frozen=True)
class Recipe:
    """One configuration of the paper's experiments: ``name`` (the label in results, e.g. ``"mf_disp"``),
    ``task``, the five parts (module docstring) and ``quick``, the field changes ``--quick`` applies."""

    name: str
    task: str = "lift"
    data: DataConfig = field(default_factory=DataConfig)
    policy: VelocityNetConfig = field(default_factory=VelocityNetConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    training: TrainConfig = field(default_factory=TrainConfig)
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    quick: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Every part checks its fields; here what spans parts, so a bad configuration fails before any
        work is done."""
        try:
            get_task(self.task)
        except KeyError as err:
            raise ValueError(err.args[0]) from None
        for part, cls in PARTS.items():
            if not isinstance(getattr(self, part), cls):
                raise TypeError(
                    f"Recipe.{part} must be a {cls.__name__}, got {type(getattr(self, part)).__name__}"
                )
        unknown = sorted(set(self.quick) - set(_PART_OF))
        if unknown:
            raise ValueError(f"quick names unknown fields {unknown}")
        if self.training.ema_decay is None:
            raise ValueError("ema_decay must be a number: a recipe evaluates the EMA policy")
        self._check_samplers()
        act_steps, chunk_len = self.evaluation.act_steps, self.data.chunk_len
        if act_steps is not None:
            check_range("act_steps", act_steps, low=1, high=chunk_len, high_name="chunk_len")

    def _check_samplers(self) -> None:
        """Every evaluated sampler integrates the kind of network the objective trains."""
        from dm1.losses import OBJECTIVES

        own = SAMPLERS[OBJECTIVES[self.objective.objective].default_sampler]
        wrong = sorted({s for s in self.evaluation.samplers if SAMPLERS[s].family != own.family})
        if wrong:
            raise ValueError(
                f"samplers {wrong} do not fit objective {self.objective.objective!r}, whose network is a "
                f"{own.family} network; choose from "
                f"{sorted(k for k, c in SAMPLERS.items() if c.family == own.family)}"
            )

    def eval_rows(self) -> list[tuple[str, int]]:
        """The evaluation's ``(sampler, nfe)`` rows, the sampler always named (the objective's own where
        ``samplers`` is empty)."""
        from dm1.losses import OBJECTIVES

        own = OBJECTIVES[self.objective.objective].default_sampler
        names = self.evaluation.samplers or (own,) * len(self.evaluation.nfe)
        return list(zip(names, self.evaluation.nfe, strict=True))

    def with_(self, **changes) -> Recipe:
        """A copy with ``changes`` applied, each named by its field alone (``name`` and ``task`` too);
        ``ValueError`` for a name no part has."""
        unknown = sorted(set(changes) - set(_PART_OF) - {"name", "task", "quick"})
        if unknown:
            raise ValueError(f"unknown recipe field(s) {unknown}; fields: {sorted(_PART_OF)}")
        top = {k: v for k, v in changes.items() if k not in _PART_OF}
        for part in PARTS:
            mine = {k: v for k, v in changes.items() if _PART_OF.get(k) == part}
            if mine:
                top[part] = replace(getattr(self, part), **mine)
        return replace(self, **top)

    def flat(self) -> dict:
        """Every field by name (``name``, ``task``, ``quick`` and each part's), as plain values."""
        out = {"name": self.name, "task": self.task}
        for part in PARTS:
            out |= asdict(getattr(self, part))
        return out | {"quick": dict(self.quick)}
