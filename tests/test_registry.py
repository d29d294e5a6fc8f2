"""A model registers itself where it is defined, and the package's imports form no circle (issue 8)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

import tactile_bayes as tb
from tactile_bayes.registry import MODEL_REGISTRY

PACKAGE = Path(tb.__file__).parent


@tb.register_model
class SlopeObservation(nn.Module):
    """A user's own observation model, defined here and nowhere in the library: ``L(s) = w * I(s)``."""

    def __init__(self, gain: float = 1.0):
        super().__init__()
        self.gain = float(gain)
        self.weight = nn.Parameter(torch.tensor([0.5]))

    def forward(self, observation, action, image):
        return self.gain * self.weight * image * observation.reshape(-1, 1, 1)

    @property
    def config(self) -> dict:
        return {"gain": self.gain}


def test_a_model_defined_in_a_test_file_round_trips_as_a_model(tmp_path):
    assert MODEL_REGISTRY["SlopeObservation"] is SlopeObservation
    model = SlopeObservation(gain=2.5)
    with torch.no_grad():
        model.weight.fill_(-1.25)
    tb.save_pretrained(model, tmp_path / "m")
    back = tb.from_pretrained(tmp_path / "m", kind="model")
    assert type(back) is SlopeObservation and back.gain == 2.5
    assert torch.equal(back.weight, model.weight)


def test_a_filter_with_a_users_model_round_trips_and_gives_the_same_beliefs(tmp_path):
    model = SlopeObservation(gain=0.5)
    filt = tb.HistogramFilter(tb.ShiftTransition(0.1), model, likelihood_scale=0.7)
    filt.save_pretrained(tmp_path / "f")
    back = tb.HistogramFilter.from_pretrained(tmp_path / "f")
    assert type(back.observation_model) is SlopeObservation and back.likelihood_scale == 0.7
    image = torch.rand(2, 6, 5, generator=torch.Generator().manual_seed(0))
    obs, acts = (
        torch.randn(2, 4, generator=torch.Generator().manual_seed(1)),
        torch.tensor([[0, 2, 1, 3]] * 2),
    )
    with torch.inference_mode():
        a = tb.replay_walks(filt, image, obs, acts).log_beliefs
        b = tb.replay_walks(back, image, obs, acts).log_beliefs
    assert torch.equal(a, b)


def test_an_unregistered_model_is_refused_with_the_decorator_named(tmp_path):
    class Unregistered(SlopeObservation):
        pass

    with pytest.raises(TypeError, match="register_model"):
        tb.save_pretrained(Unregistered(), tmp_path / "u")


def test_the_library_models_are_registered_by_their_own_modules():
    from tactile_bayes import models, observation, transitions

    for mod, names in (
        (transitions, ("ShiftTransition", "ConvTransition")),
        (observation, ("GaussianHeightObservation", "GivenLikelihood", "UniformObservation")),
        (models, ("UNetObservationModel", "FactorizedObservationModel")),
    ):
        for name in names:
            assert MODEL_REGISTRY[name] is getattr(mod, name)
    assert "_register_builtin" not in (PACKAGE / "pretrained.py").read_text()


def intra_package_imports(path: Path) -> set[str]:
    """Every ``tactile_bayes`` module ``path`` imports, at the top or inside a function (a lazy import
    is an edge too: it is what held the old circle together)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                if node.module:
                    out.add(node.module.split(".")[0])
                else:
                    out.update(a.name for a in node.names)
            elif node.level == 0 and node.module and node.module.startswith("tactile_bayes."):
                out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[1] for a in node.names if a.name.startswith("tactile_bayes."))
    return out


def test_the_import_graph_of_the_package_is_acyclic():
    modules = {p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    graph = {m: intra_package_imports(PACKAGE / f"{m}.py") & modules for m in modules}
    assert "pretrained" not in graph["histogram"] and "pretrained" not in graph["models"]
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                pytest.fail(f"import circle: {' -> '.join([*path, m, n])}")
            if n not in state:
                visit(n, [*path, m])
        state[m] = 2

    for m in sorted(modules):
        if m not in state:
            visit(m, [])


@pytest.mark.parametrize(
    "module", sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem not in ("__init__", "__main__"))
)
def test_each_module_imports_alone_in_a_fresh_interpreter(module):
    proc = subprocess.run(
        [sys.executable, "-c", f"import tactile_bayes.{module}"],
        capture_output=True,
        text=True,
        cwd=PACKAGE.parent,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
