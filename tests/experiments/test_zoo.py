"""rl_zoo3 integration: registration, our YAML files read by rl_zoo3 itself, train and enjoy end to end."""

import argparse
import subprocess
import sys

import pytest
import yaml

from sb3_driqn.hyperparams import ALGORITHMS, hyperparams_path
from sb3_driqn.zoo import _with_default_config, _with_default_threads, main, register

rl_zoo3 = pytest.importorskip("rl_zoo3")


def test_registration_adds_our_algorithms_and_names():
    import rl_zoo3.exp_manager
    import rl_zoo3.utils

    from sb3_driqn.common.buffers import GroupedReplayBuffer
    from sb3_driqn.driqn import DRIQN
    from sb3_driqn.iqn import IQN

    register()
    register()  # idempotent
    assert rl_zoo3.utils.ALGOS["iqn"] is IQN and rl_zoo3.utils.ALGOS["driqn"] is DRIQN
    assert rl_zoo3.exp_manager.GroupedReplayBuffer is GroupedReplayBuffer
    assert rl_zoo3.exp_manager.ALGOS is rl_zoo3.utils.ALGOS


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_rl_zoo3_reads_and_preprocesses_every_entry(algo, tmp_path):
    from rl_zoo3.exp_manager import ExperimentManager

    register()
    for env_id in yaml.safe_load(hyperparams_path(algo).read_text()):
        manager = ExperimentManager(
            argparse.Namespace(), algo, env_id, str(tmp_path), config=str(hyperparams_path(algo)), verbose=0
        )
        hyperparams, _ = manager.read_hyperparameters()
        processed, _, _, _ = manager._preprocess_hyperparams(hyperparams)
        assert isinstance(processed["policy_kwargs"], dict), env_id
        if algo == "driqn" and env_id.startswith("usv_nav/"):
            assert processed["replay_buffer_class"].__name__ == "GroupedReplayBuffer"
            assert processed["substitution"] == "output_layer"


def test_default_configuration_file_is_ours_when_rl_zoo3_has_none():
    assert _with_default_config(["--algo", "driqn", "--env", "CartPole-v1"])[-2:] == ["-conf", str(hyperparams_path("driqn"))]
    assert _with_default_config(["--algo=iqn"])[-1] == str(hyperparams_path("iqn"))
    assert _with_default_config(["--algo", "dqn", "--env", "usv_nav/MarineNav-v0"])[-1] == str(hyperparams_path("dqn"))
    assert _with_default_config(["--algo", "dqn", "--env", "CartPole-v1"]) == ["--algo", "dqn", "--env", "CartPole-v1"]
    assert _with_default_config(["--algo", "iqn", "-conf", "mine.yml"]) == ["--algo", "iqn", "-conf", "mine.yml"]


def test_one_torch_thread_unless_the_arguments_say_otherwise(monkeypatch):
    assert _with_default_threads(["--algo", "iqn"]) == ["--algo", "iqn", "--num-threads", "1"]
    assert _with_default_threads(["--algo", "iqn", "--num-threads", "4"]) == ["--algo", "iqn", "--num-threads", "4"]
    assert _with_default_threads(["--num-threads=-1"]) == ["--num-threads=-1"]
    seen = []
    monkeypatch.setattr("rl_zoo3.enjoy.enjoy", lambda: seen.append(list(sys.argv)))
    main(["enjoy", "--algo", "iqn", "--env", "CartPole-v1"])
    assert seen[0][-2:] == ["--num-threads", "1"]


def test_train_driqn_on_the_noisy_env_in_a_subprocess_then_enjoy(tmp_path):
    command = [sys.executable, "-m", "sb3_driqn.zoo", "train", "--algo", "driqn", "--env", "usv_nav/MarineNavNoisy-v0"]
    command += ["--env-kwargs", "level:0.4", "-n", "300", "-params", "learning_starts:100", "buffer_size:1000"]
    command += ["-f", str(tmp_path), "--eval-freq", "-1", "--seed", "3", "--num-threads", "1"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    run = tmp_path / "driqn" / "usv_nav-MarineNavNoisy-v0_1"
    # rl_zoo3 dumps an OrderedDict and reads it back with the unsafe loader; so do we (a file we just wrote)
    saved = yaml.load((run / "usv_nav-MarineNavNoisy-v0" / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(saved)["env_kwargs"] == {"level": 0.4}

    from sb3_driqn.driqn import DRIQN

    model = DRIQN.load(run / "usv_nav-MarineNavNoisy-v0.zip", device="cpu")
    assert model.num_timesteps == 300 and model.learning_starts == 100 and model.substitution == "output_layer"
    assert model.replay_buffer is None or model.replay_buffer.buffer_size == 1000

    # rl_zoo3's enjoy, in this process, on the run just written (the saved env_kwargs are reused)
    main(["enjoy", "--algo", "driqn", "--env", "usv_nav/MarineNavNoisy-v0", "-f", str(tmp_path), "-n", "30", "--no-render"])


def test_train_iqn_and_driqn_on_cartpole_in_process(tmp_path):
    for algo in ("iqn", "driqn"):
        arguments = ["--algo", algo, "--env", "CartPole-v1", "-n", "300", "-f", str(tmp_path), "--eval-freq", "-1"]
        main(["train", *arguments, "-params", "learning_starts:100", "gradient_steps:16", "--seed", "0"])
        assert (tmp_path / algo / "CartPole-v1_1" / "CartPole-v1.zip").is_file()


def test_usage_errors():
    with pytest.raises(SystemExit, match="unknown command 'fly'"):
        main(["fly"])
    with pytest.raises(SystemExit):  # rl_zoo3's own parser: not one of its --algo choices
        main(["train", "--algo", "not_an_algo"])


def test_optimize_has_samplers_for_iqn_and_driqn_whose_values_the_constructors_take():
    """``-optimize`` with ``--algo iqn`` was a KeyError: rl_zoo3 had no sampler for our algorithms (issue 38)."""
    optuna = pytest.importorskip("optuna")
    import rl_zoo3.hyperparams_opt as zoo_opt

    from sb3_driqn.driqn import DRIQN
    from sb3_driqn.iqn import IQN
    from sb3_driqn.zoo import ZOO_ALGOS, register

    register()
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for algo in ZOO_ALGOS:
        trial = study.ask()
        sampled = zoo_opt.HYPERPARAMS_SAMPLER[algo](trial, 2, 1, {"using_her_replay_buffer": False})
        assert "n_quantiles" not in sampled["policy_kwargs"], "an IQN constructor argument, not a policy one"
        assert zoo_opt.HYPERPARAMS_CONVERTER[algo](dict(trial.params)) == sampled
        model = (IQN if algo == "iqn" else DRIQN)("MlpPolicy", "CartPole-v1", buffer_size=5000, **sampled)
        assert model.n_quantiles == sampled["n_quantiles"] and model.batch_size == sampled["batch_size"]


def test_rl_zoo3_trains_driqn_with_label_free_groups_from_a_yaml_entry(tmp_path):
    """docs/grouping.md's rl_zoo3 example: an entry with ``grouping: auto`` and ``group_key: null``."""
    from sb3_driqn.common.inferred_groups import InferredGroupReplayBuffer
    from sb3_driqn.driqn import DRIQN

    conf = tmp_path / "driqn-own.yml"
    conf.write_text(
        "CartPole-v1:\n  n_timesteps: 300\n  policy: MlpPolicy\n  grouping: auto\n  group_key: null\n"
        "  learning_starts: 100\n  buffer_size: 1000\n  policy_kwargs: 'dict(net_arch=[16])'\n"
    )
    arguments = ["--algo", "driqn", "--env", "CartPole-v1", "-conf", str(conf), "-f", str(tmp_path), "--eval-freq", "-1"]
    main(["train", *arguments, "--seed", "0"])
    model = DRIQN.load(tmp_path / "driqn" / "CartPole-v1_1" / "CartPole-v1.zip", device="cpu")
    assert model.replay_buffer_class is InferredGroupReplayBuffer and model.group_key is None
