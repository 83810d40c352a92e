"""rl-baselines3-zoo integration: add IQN and DRIQN to rl_zoo3, then run rl_zoo3's own ``train`` or ``enjoy``.

rl_zoo3 fixes the choices of ``--algo`` from its ``ALGOS`` dictionary when its parser is built, and evaluates
``policy_kwargs`` and ``replay_buffer_class`` strings of the hyperparameter files in its own module. So
:func:`register` adds our algorithms to ``ALGOS`` and our names (``GroupedReplayBuffer``,
``NavigationFeaturesExtractor``) to that namespace, and imports :mod:`usv_nav` so that its environment ids
exist, before :func:`main` hands over to rl_zoo3::

    python -m sb3_driqn.zoo train --algo driqn --env usv_nav/MarineNavNoisy-v0 --env-kwargs level:0.4
    python -m sb3_driqn.zoo train --algo iqn --env CartPole-v1 -n 20000
    python -m sb3_driqn.zoo enjoy --algo driqn --env usv_nav/MarineNavNoisy-v0 -f logs/ --no-render

Every other rl_zoo3 option works as documented by rl_zoo3. Without ``-conf``, IQN and DRIQN (and DQN on a
``usv_nav`` environment) read the hyperparameter files shipped in :mod:`sb3_driqn.hyperparams`. DRIQN-W is
DRIQN with ``-params "substitution:'whole_network'"``. Without ``--num-threads``, torch uses one thread, as
``sb3-driqn train`` does (rl_zoo3's own default is torch's, every core, which is slower for these small networks
and much slower on a loaded machine); ``--num-threads N`` sets another number, ``--num-threads -1`` gives torch's
default back.

Hyperparameter optimisation (``-optimize``) samples, for IQN and DRIQN, DQN's space of rl_zoo3 (learning rate,
gamma, batch size, train frequency and gradient steps, exploration, target update interval, net_arch) and IQN's
``n_quantiles`` (a constructor argument of IQN, not a policy one as in QR-DQN); :func:`register` adds those
samplers to rl_zoo3. For DRIQN ``batch_size`` is each group's mini-batch.

``frame_stack: k`` (rl_zoo3's own key, in a file or ``-params frame_stack:4``) gives the policy the last ``k``
observations through :class:`usv_nav.history.FrameHistory`, as ``sb3-driqn train`` does, instead of rl_zoo3's
``VecFrameStack``: the values are laid out the same way, but ``VecFrameStack`` repeats the bounds value by value,
which mislabels every channel but the first, and the navigation features extractor must be told ``n_frames``
(:func:`frame_history_hyperparams` does both, for ``train`` and for ``enjoy``).
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from typing import Any

from sb3_driqn.hyperparams import check_frame_stack, evaluation_namespace, frame_history_policy_kwargs, hyperparams_path

__all__ = ["ZOO_ALGOS", "frame_history_hyperparams", "register", "main"]

#: The ``--algo`` names this module adds to rl_zoo3.
ZOO_ALGOS = ("iqn", "driqn", "driqn-qp-only")
#: torch threads of ``train`` and ``enjoy`` unless ``--num-threads`` is given (as ``sb3-driqn train --threads``).
DEFAULT_NUM_THREADS = 1
_COMMANDS = ("train", "enjoy")
#: The gym wrapper that replaces rl_zoo3's VecFrameStack, as rl_zoo3's ``env_wrapper`` names it.
_FRAME_HISTORY = "usv_nav.history.FrameHistory"


def frame_history_hyperparams(hyperparams: Mapping[str, Any]) -> dict[str, Any]:
    """An rl_zoo3 entry with ``frame_stack: k`` turned into ``env_wrapper`` :class:`usv_nav.history.FrameHistory`
    of ``k`` frames (after any wrapper the entry has, so the history is outermost), and the navigation features
    extractor's ``n_frames=k`` in ``policy_kwargs`` (a string there is evaluated with our names first); entries
    without ``frame_stack`` come back as they are.

    :raises ValueError: ``frame_stack`` is not a positive integer
    """
    hyperparams = dict(hyperparams)
    if "frame_stack" not in hyperparams:
        return hyperparams
    frame_stack = check_frame_stack(hyperparams.pop("frame_stack"), "hyperparameter frame_stack")
    if frame_stack == 1:
        return hyperparams
    wrappers = hyperparams.get("env_wrapper")
    wrappers = [] if wrappers is None else list(wrappers) if isinstance(wrappers, list) else [wrappers]
    hyperparams["env_wrapper"] = [*wrappers, {_FRAME_HISTORY: {"n_frames": frame_stack}}]
    policy_kwargs = hyperparams.get("policy_kwargs")
    if isinstance(policy_kwargs, str):
        policy_kwargs = eval(policy_kwargs, {"__builtins__": {}}, evaluation_namespace())  # noqa: S307 - rl_zoo3's format
    policy_kwargs = frame_history_policy_kwargs(hyperparams.get("policy", "MlpPolicy"), policy_kwargs, frame_stack)
    if policy_kwargs:
        hyperparams["policy_kwargs"] = policy_kwargs
    return hyperparams


def register() -> None:
    """Add IQN, DRIQN and the names our hyperparameter files use to rl_zoo3 (idempotent)."""
    try:
        import rl_zoo3.exp_manager
        import rl_zoo3.utils
    except ImportError as error:
        raise ImportError("the rl_zoo3 integration needs rl_zoo3: pip install 'sb3-driqn[zoo]'") from error
    import usv_nav  # noqa: F401  (registers the usv_nav/... environment ids)

    from sb3_driqn.driqn import DRIQN
    from sb3_driqn.iqn import IQN

    # One dict object, imported by rl_zoo3.train, enjoy and exp_manager: updating it updates them all.
    rl_zoo3.utils.ALGOS["iqn"] = IQN
    rl_zoo3.utils.ALGOS["driqn"] = DRIQN
    rl_zoo3.utils.ALGOS["driqn-qp-only"] = DRIQN  # its file driqn-qp-only.yml sets the control's arguments
    for name, value in evaluation_namespace().items():
        if name not in ("dict", "list", "tuple", "nn", "th"):
            setattr(rl_zoo3.exp_manager, name, value)
    _register_samplers()
    _replace_frame_stacking()


def _register_samplers() -> None:
    """Add IQN's sampler and converter to rl_zoo3's ``-optimize`` tables (they are keyed by ``--algo``)."""
    try:
        import rl_zoo3.hyperparams_opt as zoo_opt
    except ImportError:  # optuna missing: rl_zoo3 says so itself when -optimize is asked for
        return

    def convert_iqn_params(sampled: dict) -> dict:
        sampled = dict(sampled)
        n_quantiles = sampled.pop("n_quantiles", None)
        hyperparams = zoo_opt.convert_offpolicy_params(sampled)
        if n_quantiles is not None:  # a constructor argument of IQN (QR-DQN's goes into policy_kwargs)
            hyperparams["n_quantiles"] = n_quantiles
        return hyperparams

    def sample_iqn_params(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict:
        """DQN's space of rl_zoo3 plus IQN's ``n_quantiles`` (the fractions sampled per step for the loss)."""
        # rl_zoo3's DQN sampler moves a sampled n_quantiles into policy_kwargs when this key is present at all
        arguments = {key: value for key, value in additional_args.items() if key != "sample_qrdqn"}
        hyperparams = zoo_opt.sample_dqn_params(trial, n_actions, n_envs, arguments)
        hyperparams["n_quantiles"] = trial.suggest_categorical("n_quantiles", [8, 16, 32, 64])
        return hyperparams

    for algo in ZOO_ALGOS:
        zoo_opt.HYPERPARAMS_SAMPLER[algo] = sample_iqn_params
        zoo_opt.HYPERPARAMS_CONVERTER[algo] = convert_iqn_params


def _replace_frame_stacking() -> None:
    """Route rl_zoo3's ``frame_stack`` through :func:`frame_history_hyperparams` in ``train`` (the experiment
    manager's preprocessing of an entry) and ``enjoy`` (its test environment), once."""
    import rl_zoo3.enjoy
    import rl_zoo3.exp_manager
    import rl_zoo3.utils

    manager = rl_zoo3.exp_manager.ExperimentManager
    preprocess = manager._preprocess_hyperparams
    if not getattr(preprocess, "_sb3_driqn_history", False):

        def _preprocess_hyperparams(self: Any, hyperparams: dict[str, Any]) -> Any:
            return preprocess(self, frame_history_hyperparams(hyperparams))

        _preprocess_hyperparams._sb3_driqn_history = True  # type: ignore[attr-defined]
        manager._preprocess_hyperparams = _preprocess_hyperparams
    create_test_env = rl_zoo3.utils.create_test_env
    if not getattr(create_test_env, "_sb3_driqn_history", False):

        def _create_test_env(*args: Any, hyperparams: dict[str, Any] | None = None, **kwargs: Any) -> Any:
            return create_test_env(*args, hyperparams=frame_history_hyperparams(hyperparams or {}), **kwargs)

        _create_test_env._sb3_driqn_history = True  # type: ignore[attr-defined]
        rl_zoo3.utils.create_test_env = _create_test_env
        rl_zoo3.enjoy.create_test_env = _create_test_env  # imported by name there


def _option_value(arguments: Sequence[str], *names: str) -> str | None:
    for position, argument in enumerate(arguments):
        for name in names:
            if argument == name and position + 1 < len(arguments):
                return arguments[position + 1]
            if argument.startswith(name + "="):
                return argument.split("=", 1)[1]
    return None


def _with_default_config(arguments: list[str]) -> list[str]:
    """Add ``-conf <our file>`` when rl_zoo3 would otherwise look for a file of its own that lacks our entries."""
    if _option_value(arguments, "-conf", "--conf-file") is not None:
        return arguments
    algo = _option_value(arguments, "--algo")
    env_id = _option_value(arguments, "--env") or ""
    if algo in ZOO_ALGOS or (algo == "dqn" and env_id.startswith("usv_nav/")):
        return [*arguments, "-conf", str(hyperparams_path(algo))]
    return arguments


def _with_default_threads(arguments: list[str]) -> list[str]:
    """Add ``--num-threads 1`` unless the arguments choose a number (``-1``: torch's default)."""
    if _option_value(arguments, "--num-threads") is not None:
        return arguments
    return [*arguments, "--num-threads", str(DEFAULT_NUM_THREADS)]


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m sb3_driqn.zoo {train,enjoy} [rl_zoo3 options]``.

    :param argv: the arguments (default: ``sys.argv[1:]``)
    """
    arguments = list(sys.argv[1:] if argv is None else argv)
    if not arguments or arguments[0] in ("-h", "--help"):
        print(__doc__)
        print(f"usage: python -m sb3_driqn.zoo {{{','.join(_COMMANDS)}}} [rl_zoo3 options, see --help of each]")
        return
    command, options = arguments[0], arguments[1:]
    if command not in _COMMANDS:
        raise SystemExit(f"unknown command {command!r}; choose one of {list(_COMMANDS)} (then rl_zoo3's options)")
    register()
    options = _with_default_threads(options)
    if command == "train":
        from rl_zoo3.train import train as zoo_command

        options = _with_default_config(options)
    else:
        from rl_zoo3.enjoy import enjoy as zoo_command
    saved_argv = sys.argv
    sys.argv = [f"sb3_driqn.zoo {command}", *options]
    try:
        zoo_command()
    finally:
        sys.argv = saved_argv


if __name__ == "__main__":
    main()
