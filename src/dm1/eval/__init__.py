"""Evaluation of dm1 policies on robosuite tasks with torchrl collectors (see ``docs/envs.md``).

- :func:`evaluate` (module :mod:`dm1.eval.evaluate`) of a policy in an :class:`EvalSetup` (module
  :mod:`dm1.eval.setup`; :meth:`EvalSetup.for_policy` reads it from a :class:`LoadedPolicy`): rollouts, success rate with a Wilson interval,
  return, length, policy latency, env throughput; JSON via :func:`write_json`. A NaN or inf action
  stops it with :class:`NonFiniteActionError` (module :mod:`dm1.eval.finite`).
- :data:`EVAL_SEED_OFFSET` (module :mod:`dm1.eval.seeds`): evaluation env seeds are ``>= 1_000_000``,
  demonstration seeds below; :data:`DEFAULT_EVAL_SEED` (100): the seed of ``dm1-eval`` and the recipes.
- ``python -m dm1.eval`` (module :mod:`dm1.eval.cli`); checkpoints are read by :func:`load_policy`
  (:mod:`dm1.train.inference_checkpoint`, re-exported here with :class:`LoadedPolicy`).
"""

from dm1.eval.evaluate import Episode, EpisodeCallback, evaluate
from dm1.eval.finite import NonFiniteActionError
from dm1.eval.policy_loading import load_factory
from dm1.eval.results import EvalResult, ResultFileError, read_result, write_json
from dm1.eval.seeds import DEFAULT_EVAL_SEED, EVAL_SEED_OFFSET, EVAL_SEED_STRIDE, eval_base_seed
from dm1.eval.setup import HEARTBEAT_TIMEOUT_S, EvalSetup, check_obs_keys
from dm1.eval.stats import wilson_interval
from dm1.eval.workers import EvaluationWorkerError
from dm1.train.inference_checkpoint import LoadedPolicy, load_policy

__all__ = [
    "DEFAULT_EVAL_SEED",
    "EVAL_SEED_OFFSET",
    "EVAL_SEED_STRIDE",
    "HEARTBEAT_TIMEOUT_S",
    "Episode",
    "EpisodeCallback",
    "EvalResult",
    "EvalSetup",
    "EvaluationWorkerError",
    "LoadedPolicy",
    "NonFiniteActionError",
    "ResultFileError",
    "check_obs_keys",
    "eval_base_seed",
    "evaluate",
    "load_factory",
    "load_policy",
    "read_result",
    "wilson_interval",
    "write_json",
]
