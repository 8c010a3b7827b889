"""Every CLI command on every shipped scenario, at tiny sizes: no command/domain pair goes
untested (`asrl compile racing_2opp` once crashed on an attribute only navigation had).

Each (scenario, command) is its own test. Commands that read a run, a grid or a sweep (plot,
report, sweep, ship) take them from a per-scenario cache that makes them on first use, so any
one test also runs alone."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

import asrl_cli
from asrl_cli.cli import app
from asrl_cli.scenario.registry import load_scenario, shipped_dir, shipped_scenarios

runner = CliRunner()
SCENARIOS = shipped_scenarios()

# Episodes cut short per domain, and a key to sweep that every scenario of the domain has.
SHORT = {"navigation": ["world.timeout_steps=12"], "racing": ["world.timeout_s=1.0"]}
SWEEP_KEY = {"navigation": "world.timeout_steps=10,12", "racing": "world.timeout_s=0.8,1.0"}
TINY_UPDATE = {  # per algorithm family: its own keys for one small update
    "asrl": ["steps_per_env=64", "minibatches=2", "epochs=1"],
    "omnisafe": ["steps_per_epoch=64", "update_iters=1"],
}
TINY_TRAINING = [
    "training.num_envs=1",
    "training.eval_every_updates=1",
    "training.eval_episodes=1",
    "training.rollout_workers=0",
]


def sets(values: list[str]) -> list[str]:
    return [arg for v in values for arg in ("--set", v)]


def invoke(*args) -> str:
    result = runner.invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, f"asrl {' '.join(map(str, args))}\n{result.output}"
    assert "Traceback" not in result.output
    return result.output


class Artefacts:
    """A scenario's training run, grid and sweep, each made once when first needed."""

    def __init__(self, name: str, root: Path):
        self.name, self.root = name, root
        spec = load_scenario(name).spec
        self.domain = spec.world.kind
        # without the safety layer (the safe-RL baselines' scenarios) there is no gamma to give
        self.filtered = bool(spec.agents.ego.safety.filter)
        self.gamma = ["--gamma", "0.5"] if self.filtered else []
        family = "asrl" if spec.training.algorithm.name == "asrl" else "omnisafe"
        self.training = [*TINY_TRAINING, *(f"training.algorithm.{k}" for k in TINY_UPDATE[family])]
        self.short = sets(SHORT[self.domain])
        self._made: dict[str, Path] = {}

    def _once(self, key: str, make) -> Path:
        if key not in self._made:
            self._made[key] = make(self.root / key)
        return self._made[key]

    def run(self) -> Path:
        def make(runs: Path) -> Path:
            invoke("train", self.name, "--steps", "64", "--seed", "1", "--runs", runs,
                   "--no-progress", *self.short, *sets(self.training))  # fmt: skip
            (run,) = runs.iterdir()
            return run

        return self._once("runs", make)

    def policy(self) -> Path:
        return self.run() / "checkpoints" / "last.pt"

    def grid(self) -> Path:
        def make(out: Path) -> Path:
            invoke("grid", self.name, "--gammas", "1", "--episodes", "1", "--out", out,
                   *self.short)  # fmt: skip
            return out

        return self._once("grid", make)

    def sweep(self) -> Path:
        def make(out: Path) -> Path:
            invoke("sweep", "--policy", self.policy(), "--scenario", self.name,
                   "--vary", SWEEP_KEY[self.domain], "--episodes", "1", "--out", out,
                   *self.short)  # fmt: skip
            return out

        return self._once("sweep", make)


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory):
    cache: dict[str, Artefacts] = {}

    def get(name: str) -> Artefacts:
        if name not in cache:
            cache[name] = Artefacts(name, tmp_path_factory.mktemp(name))
        return cache[name]

    return get


def check_validate(a: Artefacts, tmp: Path) -> None:
    assert "ok" in invoke("validate", a.name)


def check_compile(a: Artefacts, tmp: Path) -> None:
    out = invoke("compile", a.name, *a.short)
    assert "safety QP" in out and "barriers" in out


def check_eval(a: Artefacts, tmp: Path) -> None:
    invoke("eval", "--scenario", a.name, *a.gamma, "--episodes", "1", "--out", tmp,
           *a.short)  # fmt: skip
    summary = json.loads((tmp / "summary.json").read_text())
    assert summary["episodes"] == 1
    assert len((tmp / "episodes.csv").read_text().strip().splitlines()) == 2


def check_eval_od_cbf(a: Artefacts, tmp: Path) -> None:
    if not a.filtered:  # refused: there is no filter for OD-CBF to set
        result = runner.invoke(app, ["eval", "--scenario", a.name, "--od-cbf", "0.5",
                                     "--episodes", "1", "--out", str(tmp)])  # fmt: skip
        assert result.exit_code == 2 and "no safety layer" in result.output
        assert "Traceback" not in result.output
        return
    invoke("eval", "--scenario", a.name, "--od-cbf", "0.5", "--episodes", "1", "--out", tmp,
           *a.short)  # fmt: skip
    assert json.loads((tmp / "summary.json").read_text())["episodes"] == 1


def check_eval_policy(a: Artefacts, tmp: Path) -> None:
    invoke("eval", "--policy", a.policy(), "--scenario", a.name, "--episodes", "1",
           "--out", tmp, *a.short)  # fmt: skip
    assert json.loads((tmp / "summary.json").read_text())["episodes"] == 1


def check_render(a: Artefacts, tmp: Path) -> None:
    invoke("render", "--scenario", a.name, *a.gamma, "--out", tmp / "ep.gif", *a.short)
    assert (tmp / "ep.gif").stat().st_size > 0


def check_bench(a: Artefacts, tmp: Path) -> None:
    out = invoke("bench", a.name, "--agents", "3", "--steps", "10", "--json", *a.short)
    figures = json.loads(out)
    assert figures["rl_steps"] == 10 and figures["rl_step_ms_median"] > 0


def check_train(a: Artefacts, tmp: Path) -> None:
    run = a.run()
    assert (run / "checkpoints" / "last.pt").is_file()
    assert len((run / "progress.csv").read_text().strip().splitlines()) >= 2


def check_grid(a: Artefacts, tmp: Path) -> None:
    assert len((a.grid() / "results.csv").read_text().strip().splitlines()) >= 3


def check_sweep(a: Artefacts, tmp: Path) -> None:
    assert (a.sweep() / "sweep.csv").is_file()


def check_plot(a: Artefacts, tmp: Path) -> None:
    invoke("plot", a.run(), "--out", tmp / "curves.png")
    assert (tmp / "curves.png").stat().st_size > 0


def check_report(a: Artefacts, tmp: Path) -> None:
    invoke("report", a.grid(), a.sweep(), a.run(), "--out", tmp / "report")
    assert (tmp / "report" / "index.md").is_file()


def check_ship(a: Artefacts, tmp: Path) -> None:
    gammas = "0.5" if a.filtered else ""
    invoke("ship", a.run(), "--name", "smoke", "--scenario", a.name, "--gammas", gammas,
           "--episodes", "1")  # fmt: skip
    assert (tmp / "policies" / "smoke.pt").is_file()
    if a.filtered:
        assert "S-CBF gamma=0.5" in (tmp / "policies" / "smoke.md").read_text()


CHECKS = {name[len("check_") :]: fn for name, fn in globals().items() if name.startswith("check_")}
# The commands that train first. In CI they run on the scenarios of the shipped policies (every
# domain, both nominal families); on the variants that only change numbers (robot counts,
# opponent speeds, opponent planners) they run with -m slow.
TRAINING = {"train", "eval_policy", "sweep", "plot", "report", "ship"}
POLICY_SCENARIOS = {p.stem for p in shipped_dir("policies").glob("*.pt")}
CASES = [
    pytest.param(
        scenario,
        command,
        marks=[pytest.mark.slow]
        if command in TRAINING and scenario not in POLICY_SCENARIOS
        else [],
        id=f"{scenario}-{command}",
    )
    for scenario in SCENARIOS
    for command in CHECKS
]


def test_every_policy_scenario_is_shipped():
    assert POLICY_SCENARIOS and POLICY_SCENARIOS <= set(SCENARIOS)


def learnable(name: str) -> bool:
    """The scenario gives a policy something to choose (an action or a gamma head)."""
    return sum(asrl_cli.make(name).unwrapped.action_heads.values()) > 0


@pytest.mark.parametrize(("scenario", "command"), CASES)
def test_command_on_shipped_scenario(scenario, command, artefacts, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # ship writes policies/ under the working directory
    a = artefacts(scenario)
    if command in TRAINING and not learnable(scenario):  # plaza_fixed: fixed gamma, MPC nominal
        if command != "train":
            pytest.skip(f"{scenario} has no policy head: there is no run to {command}")
        args = ["train", scenario, "--steps", "64", "--runs", str(tmp_path / "runs")]
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and "action heads" in result.output
        assert "Traceback" not in result.output and not (tmp_path / "runs").exists()
        return
    CHECKS[command](a, tmp_path)
