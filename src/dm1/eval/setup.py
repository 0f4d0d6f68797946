"""``EvalSetup``: everything one evaluation of a policy is run with, in one object.

:func:`dm1.eval.evaluate` takes the policy and an ``EvalSetup``; each env (in-process or in a worker,
:func:`dm1.eval.rollout.roll_out_env`) is built from the same object. For a policy with a contract (a
:class:`~dm1.train.LoadedPolicy`, as ``dm1.eval.load_policy`` returns), :meth:`EvalSetup.for_policy`
reads the task and observation setup from its spec, so only what the run asks for is given::

    setup = EvalSetup.for_policy(loaded, episodes=50, num_envs=2, nfe=1, seed=7)
    result = evaluate(loaded.policy, setup)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dm1.data.normalize import MinMaxNormalizer
from dm1.data.robomimic_file import file_obs_key
from dm1.envs.robosuite_import import OBS_MODES
from dm1.eval.seeds import DEFAULT_EVAL_SEED
from dm1.nn import PolicySpec
from dm1.samplers import SAMPLERS
from dm1.tasks import get_task
from dm1.train.inference_checkpoint import LoadedPolicy
from dm1.utils.checks import check_at_least, check_range
from dm1.utils.dataclass_flags import flag_field

__all__ = ["HEARTBEAT_TIMEOUT_S", "EvalSetup", "check_obs_keys"]

HEARTBEAT_TIMEOUT_S = 120.0
"""Default silence after which a worker is given up (building an image env can take ~30 s)."""


@dataclass(frozen=True)
class EvalSetup:
    """One evaluation.

    Where:
        task: a name from :data:`dm1.tasks.TASKS`.
        max_episode_steps: control steps before an episode is cut (``None``: the task's robomimic horizon).
    What the policy sees and does (its contract; :meth:`for_policy` takes it from the spec):
        obs, cameras, image_size, obs_horizon, normalizer: the env's observations
            (:func:`dm1.envs.make_env`); ``normalizer=None``: raw units.
        chunk_len: the policy's chunk length ``H`` (``None``: its ``chunk_len`` attribute, as a
            :class:`~dm1.nn.FlowPolicy` states it; a module without one is asked once on a fake input).
        act_steps: actions executed per chunk before re-planning (``None``: the whole chunk).
        nfe: number of function evaluations set on the policy (``None``: leave it).
        sampler: the sampler set on the policy, a key of :data:`dm1.samplers.SAMPLERS` of the family its
            network was trained for (e.g. ``"ddim"`` for a DDPM-trained one; ``None``: leave it).
    What is counted:
        episodes: episodes counted (:mod:`dm1.eval.evaluate`); num_envs: envs, each with its own worker
            process and copy of the policy when > 1 (capped at ``episodes``); seed: the evaluation seed
            (>= 0; env seeds follow :mod:`dm1.eval.seeds`); method: the label stored in the result.
    Limits:
        deadline_s: the whole evaluation's time limit in seconds (``None``: none); past it the evaluation
            raises an error naming an unfinished env and its seed, never a rate from fewer episodes.
        heartbeat_timeout_s: with ``num_envs > 1``, a worker silent this long (stopped, hung) ends the
            evaluation with :class:`~dm1.eval.workers.EvaluationWorkerError` naming its env and seed.
    """

    task: str = field(metadata={"flag": None})  # dm1-eval: --task, default the policy's
    episodes: int = flag_field(50, "episodes to count")
    num_envs: int = flag_field(
        1, "envs, each in its own worker process; under torchrun, shared among the ranks"
    )
    seed: int = flag_field(DEFAULT_EVAL_SEED, "evaluation seed (env seeds follow dm1.eval.seeds)")
    nfe: int | None = flag_field(None, "NFE to set on the policy", shown="the policy's")
    sampler: str | None = flag_field(
        None, "sampler to set on the policy", shown="the policy's", choices=(None, *sorted(SAMPLERS))
    )
    act_steps: int | None = flag_field(
        None, "actions of a chunk executed before re-planning", shown="the policy's"
    )
    max_episode_steps: int | None = flag_field(
        None, "episode limit in control steps", shown="the task's robomimic horizon"
    )
    obs: str = field(default="low_dim", metadata={"flag": None})  # the contract: from the policy's spec
    cameras: tuple[str, ...] = field(default=(), metadata={"flag": None})
    image_size: int = field(default=84, metadata={"flag": None})
    obs_horizon: int = field(default=1, metadata={"flag": None})
    chunk_len: int | None = field(default=None, metadata={"flag": None})
    normalizer: MinMaxNormalizer | None = field(default=None, metadata={"flag": None})
    method: str = flag_field("unknown", "label in the results", shown="the policy's")
    deadline_s: float | None = flag_field(None, "time limit of the whole evaluation in seconds (none: none)")
    heartbeat_timeout_s: float = flag_field(
        HEARTBEAT_TIMEOUT_S,
        "with --num-envs > 1, end the evaluation when a worker is silent this many seconds",
        flag="--heartbeat-timeout",
    )

    def __post_init__(self) -> None:
        try:
            get_task(self.task)
        except KeyError as err:
            raise ValueError(err.args[0]) from None
        object.__setattr__(self, "cameras", tuple(self.cameras or ()))
        if self.obs not in OBS_MODES:
            raise ValueError(f"obs must be one of {list(OBS_MODES)}, got {self.obs!r}")
        check_at_least(self, ("episodes", "num_envs", "obs_horizon"))
        check_at_least(self, ("seed",), 0)
        for name in ("nfe", "act_steps", "max_episode_steps", "chunk_len"):
            check_range(name, getattr(self, name), low=1, none_ok=True)
        if self.act_steps is not None and self.chunk_len is not None:
            check_range("act_steps", self.act_steps, low=1, high=self.chunk_len, high_name="chunk_len")
        check_range("deadline_s", self.deadline_s, low=0, low_inclusive=False, none_ok=True, suffix="seconds")
        if self.sampler is not None and self.sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {self.sampler!r}; choose from {sorted(SAMPLERS)}")
        check_range(
            "heartbeat_timeout_s",
            self.heartbeat_timeout_s,
            low=0,
            low_inclusive=False,
            finite=True,
            suffix="seconds",
        )

    @classmethod
    def for_policy(cls, loaded: LoadedPolicy, task: str | None = None, **changes) -> EvalSetup:
        """The setup of ``loaded`` as its spec states it: ``task`` (default the spec's; ``ValueError``
        when they differ or neither is known, :meth:`~dm1.train.LoadedPolicy.resolve_task`), the
        observation setup, chunk length, executed actions, normaliser and method label; ``changes``
        (any other field, e.g. ``episodes``, ``nfe``, ``seed``; ``act_steps=None`` keeps the spec's)
        on top. ``ValueError`` when the policy was trained on other observation keys than the task's
        env gives (:func:`check_obs_keys`)."""
        spec, task = loaded.spec, loaded.resolve_task(task)
        check_obs_keys(spec, task)
        if changes.get("act_steps") is None:
            changes["act_steps"] = spec.act_steps
        if changes.get("method") is None:
            changes["method"] = loaded.method
        return cls(
            task=task,
            obs=spec.obs,
            cameras=tuple(spec.cameras),
            image_size=spec.image_size,
            obs_horizon=spec.obs_horizon,
            chunk_len=spec.chunk_len,
            normalizer=loaded.normalizer,
            **changes,
        )

    @property
    def episode_limit(self) -> int:
        """``max_episode_steps``, or the task's robomimic horizon when it is ``None``."""
        return self.max_episode_steps or get_task(self.task).max_episode_steps


def check_obs_keys(spec: PolicySpec, task: str) -> None:
    """``ValueError`` naming both when the policy was trained on other low-dim observation keys (or
    another order) than the env of ``task`` concatenates into ``"observation"`` in the policy's
    observation mode (:meth:`~dm1.tasks.TaskSpec.observation_keys`); a spec without ``obs_keys`` is
    not checked."""
    env_keys = tuple(file_obs_key(key) for key in get_task(task).observation_keys(spec.obs))
    if spec.obs_keys and tuple(spec.obs_keys) != env_keys:
        raise ValueError(
            f"the policy reads observation keys {list(spec.obs_keys)}, but the {task!r} env gives "
            f"{list(env_keys)}: it was trained on another observation layout"
        )
