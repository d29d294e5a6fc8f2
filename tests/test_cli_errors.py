"""The command-line scripts as a user meets them: one clear line and a non-zero exit for a mistake, a
traceback for a bug, ``--help`` without loading torch, defaults that work from any directory, and a
user's own model that can be shipped and loaded in a fresh process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import tactile_bayes as tb
from analysis import filter_eval
from tactile_bayes.cli import EXIT_USER_ERROR, ArgumentError, UserError, call

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def _run(*argv, cwd=ROOT, env=None):
    return subprocess.run(
        [sys.executable, *argv], cwd=cwd, env=env or ENV, capture_output=True, text=True, timeout=300
    )


# -- the shared helper ------------------------------------------------------------------------------------
def test_a_user_error_is_one_line_and_exit_status_2(capsys):
    def bad(_):
        raise ArgumentError("--episodes: expected an integer >= 1, got 0")

    with pytest.raises(SystemExit) as exit_:
        call(bad, None, prog="python -m analysis.x")
    assert exit_.value.code == EXIT_USER_ERROR
    assert capsys.readouterr().err == "python -m analysis.x: error: --episodes: expected an integer >= 1, got 0\n"

    def missing(_):
        open("/no/such/file")

    with pytest.raises(SystemExit):
        call(missing, None, prog="p")
    assert capsys.readouterr().err == "p: error: No such file or directory: /no/such/file\n"


def test_a_bug_keeps_its_traceback_and_ctrl_c_exits_quietly(capsys):
    with pytest.raises(ZeroDivisionError):
        call(lambda _: 1 / 0, None, prog="p")
    with pytest.raises(ValueError, match="deep inside"):  # a plain ValueError is not a user's mistake
        call(lambda _: (_ for _ in ()).throw(ValueError("deep inside")), None, prog="p")

    def interrupted(_):
        raise KeyboardInterrupt

    with pytest.raises(SystemExit) as exit_:
        call(interrupted, None, prog="p")
    assert exit_.value.code == 130 and capsys.readouterr().err == "p: interrupted\n"
    assert issubclass(tb.PretrainedError, UserError)


# -- the scripts ---------------------------------------------------------------------------------------------
def _one_line_error(proc, *words, prog="python -m analysis."):
    assert proc.returncode == EXIT_USER_ERROR, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prog) and ": error: " in lines[0], lines
    for w in words:
        assert w in lines[0], lines[0]


def test_scripts_report_user_mistakes_in_one_line(tmp_path):
    out = tmp_path / "walks"
    _one_line_error(_run("-m", "analysis.collect", "--out", str(out), "--scene", "kitchen"), "--scene", "kitchen")
    assert not out.exists()
    _one_line_error(
        _run("-m", "analysis.calibrate_filter", "--filter", str(tmp_path / "nope"), "--data", str(tmp_path)),
        "--filter",
    )
    _one_line_error(
        _run("-m", "analysis.train_filter", "--data", str(tmp_path / "nodata"), "--out", str(tmp_path / "run")),
        "no such directory",
    )
    assert not (tmp_path / "run").exists()
    _one_line_error(_run("-m", "analysis.filter_eval", "--filters", "nope"), "unknown filters")
    _one_line_error(
        _run("-m", "analysis.filter_eval", "--filters", "learned-unet", "--unet", str(tmp_path / "u")), "--unet"
    )
    _one_line_error(
        _run("-m", "analysis.evaluate", "--agent", "random-belief", "--task", "drawer", "--scene", "mesh",
             "--episodes", "3", "--seed", "1"),
        "--scene", "drawer",
    )  # fmt: skip
    _one_line_error(
        _run("-m", "analysis.sweep", "--agents", "random-belief", "--tasks", "navigation", "--episodes", "0",
             "--results", str(tmp_path / "sweep"), "--dry-run"),
        "--episodes", ">= 1",
    )  # fmt: skip
    assert not (tmp_path / "sweep").exists()
    _one_line_error(_run("-m", "analysis.oracle", "evaluate", "--episodes", "0"), "--episodes")
    _one_line_error(_run("-m", "analysis.build_meshes", "--rebuild", "--only", "teapot"), "--only", "teapot")


def test_agent_scripts_report_user_mistakes_in_one_line(tmp_path):
    """Training and evaluation scripts in agents/: a bad flag or a damaged --resume file is one line naming
    the script, never a traceback from inside torch's unpickler."""
    _one_line_error(_run("agents/ppo_belief.py", "--num-envs", "0"), "--num-envs", prog="python agents/ppo_belief.py")
    damaged = tmp_path / "checkpoint.pt"
    damaged.write_bytes(b"not a checkpoint")
    _one_line_error(
        _run("agents/ppo_gru.py", "--resume", str(damaged)), "--resume", "does not load",
        prog="python agents/ppo_gru.py",
    )  # fmt: skip
    _one_line_error(
        _run("agents/ppo_predict.py", "--resume", str(tmp_path / "missing.pt")), "no checkpoint file",
        prog="python agents/ppo_predict.py",
    )  # fmt: skip
    _one_line_error(
        _run("agents/random_belief.py", "--episodes", "0"), "--episodes", prog="python agents/random_belief.py"
    )


HEAVY = ("torch", "mujoco", "trimesh")


def _imported(stderr: str) -> set[str]:
    """Top-level packages in ``python -X importtime`` output (one ``import time: ... | name`` line each)."""
    names = set()
    for line in stderr.splitlines():
        if line.startswith("import time:") and "|" in line:
            names.add(line.rsplit("|", 1)[1].strip().split(".")[0])
    return names


@pytest.mark.parametrize(
    "module",
    [
        "analysis.collect",
        "analysis.calibrate_filter",
        "analysis.train_filter",
        "analysis.evaluate",
        "analysis.sweep",
        "analysis.oracle",
        "analysis.build_meshes",
        "paper_figures.make_figures",
        "paper_figures.make_all",
        "tools.plant_bugs",
    ],
)
def test_help_answers_without_loading_torch_mujoco_or_trimesh(module):
    proc = _run("-X", "importtime", "-m", module, "--help")
    assert proc.returncode == 0 and "--" in proc.stdout, proc.stderr[-2000:]
    imported = _imported(proc.stderr)
    assert "tyro" in imported, "the probe sees the script's imports"
    assert not imported & set(HEAVY), f"--help of {module} imported {sorted(imported & set(HEAVY))}"


def test_importing_the_package_and_its_cli_helper_stays_light():
    proc = _run("-c", "import sys, tactile_bayes, tactile_bayes.cli; print('torch' in sys.modules)")
    assert proc.stdout.strip() == "False", proc.stderr


# -- defaults that work from any directory -----------------------------------------------------------------
def test_the_default_unet_filter_loads_from_any_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = filter_eval.Args()
    assert filter_eval.check_args(args) == list(filter_eval.ALL_FILTERS)
    unet = filter_eval.load_filter(args.unet)
    assert type(unet.observation_model).__name__ == "UNetObservationModel"
    assert 0 < unet.likelihood_scale < 1  # shipped calibrated
    with pytest.raises(ArgumentError, match="--unet"):
        filter_eval.check_args(filter_eval.Args(filters="learned-unet", unet="results/training/unet/filter"))


# -- a user's own model, shipped and loaded in a fresh process ---------------------------------------------
USER_MODEL = '''
import torch
from torch import nn
from tactile_bayes.pretrained import register_model


@register_model
class MyObsModel(nn.Module):
    def __init__(self, scale: float = 1.0):
        super().__init__()
        self.scale = scale
        self.weight = nn.Parameter(torch.tensor(0.5))

    @property
    def config(self):
        return {"scale": self.scale}

    def forward(self, observation, action, image):
        return -self.weight * self.scale * image
'''


def test_a_user_model_ships_and_loads_once_its_module_is_imported(tmp_path):
    (tmp_path / "my_models.py").write_text(USER_MODEL)
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    save = (
        "import tactile_bayes as tb, my_models;"
        f"tb.HistogramFilter(tb.ShiftTransition(), my_models.MyObsModel(2.0)).save_pretrained({str(tmp_path / 'f')!r})"
    )
    assert _run("-c", save, env=env).returncode == 0
    load = f"import tactile_bayes as tb; tb.HistogramFilter.from_pretrained({str(tmp_path / 'f')!r})"
    proc = _run("-c", load, env=env)
    assert proc.returncode != 0
    assert "unknown observation type 'MyObsModel'" in proc.stderr
    assert "import the module that defines it" in proc.stderr and "register_model" in proc.stderr
    proc = _run("-c", "import my_models;" + load + ".observation_model.scale == 2.0 or exit(1)", env=env)
    assert proc.returncode == 0, proc.stderr
