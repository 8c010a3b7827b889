"""Does the ego's CBF condition hold at the state the simulator reaches? (run by hand)

    python benchmarks/measure_clipped_condition.py [--scenario navigation] [--episodes 16]

The simulator clips the state to the model's bounds after every step (navigation: |v| <= 6
per component). A filter that predicts the next state without those bounds can certify an
input whose predicted state is unreachable. For every ego filter call that solved a QP
(nominal input not already safe) without slack, over `episodes` seeded episodes at each of
gamma 0.2 / 0.5 / 0.9 (built-in controller, S-CBF), this recomputes every barrier row from the
compiled barrier's value function at

- the unclipped prediction: the filter's model of the ego, the declared neighbour prediction;
- the clipped prediction: the same, clipped to the ego's bounds as the simulator clips,

and counts the calls where h_next >= (1 - gamma) h holds unclipped on every row but fails on
some row once clipped (issue 14: 149 of 1,827 calls before the state bounds entered the
filter), and the calls that fail clipped at all. The evaluation is independent of the filter's
own rows (it calls only `value_fn` and `step_fn`).
"""

from __future__ import annotations

import argparse

import numpy as np

from asrl_cli.envs.factory import compile_file, env_from_compiled
from asrl_cli.evaluation.runner import BuiltinController, episode_seeds
from asrl_cli.safety.filter import NOMINAL_SAFE

TOL = 1e-9


def measure(scenario: str, gamma: float, episodes: int, seed: int, extra: list[str]) -> dict:
    over = ["safety.class_k.gamma=fixed", f"safety.class_k.value={gamma}", *extra]
    compiled = compile_file(scenario, over)
    env = env_from_compiled(compiled)
    inner, controller = env.unwrapped, BuiltinController(env)
    filter_model = getattr(compiled, "filter_model", compiled.model)
    barriers = compiled.ego_plan.barriers
    static = compiled.spec.safety.other_prediction == "static"
    calls = []
    solve_sqp = inner.filter.solve_sqp

    def recording(u_nom, rows_at, g, iterations, fallback=None, **kw):
        ep = inner.ep
        before = (ep.x.copy(), ep.theta.copy(), ep.theta_filter.copy())
        res = solve_sqp(u_nom, rows_at, g, iterations, fallback=fallback, **kw)
        calls.append((before, res.u.copy(), res.status, res.infeasible, res.fallback))
        return res

    inner.filter.solve_sqp = recording
    counts = {"solved": 0, "only_unclipped": 0, "fails_clipped": 0, "worst_margin": 0.0}
    counts["slack"] = 0
    for s in episode_seeds(seed, episodes):
        obs, _ = env.reset(seed=s)
        ep = inner.ep
        done = False
        while not done:
            calls.clear()
            obs, _, term, trunc, _ = env.step(controller.act(obs))
            done = term or trunc
            for (x, theta, theta_f), u, status, infeasible, fallback in calls:
                counts["slack"] += bool(infeasible or fallback)
                if status == NOMINAL_SAFE or infeasible or fallback:
                    continue
                counts["solved"] += 1
                free = filter_model.step_batch(x[:1], u[None], theta_f[None])[0]
                clipped = np.clip(free, ep.x_lo[0], ep.x_hi[0])
                if static:
                    others = x[1:]
                else:
                    zero = np.zeros((len(x) - 1, filter_model.nu))
                    others = compiled.model.step_batch(x[1:], zero, theta[1:])
                    others = np.clip(others, ep.x_lo[1:], ep.x_hi[1:])
                ok_free, ok_clip, worst = True, True, np.inf
                for b in barriers:
                    params = ep.barrier_params[b.name][0]
                    nb = others if b.pairwise else free[None]
                    nb_now = x[1:] if b.pairwise else x[:1]
                    now = b.values_batch(np.tile(x[0], (len(nb), 1)), nb_now, params)
                    h_free = b.values_batch(np.tile(free, (len(nb), 1)), nb, params)
                    nb_c = others if b.pairwise else clipped[None]
                    h_clip = b.values_batch(np.tile(clipped, (len(nb_c), 1)), nb_c, params)
                    keep = 1.0 - gamma  # S-CBF: one gamma for every group
                    ok_free &= bool(np.all(h_free >= keep * now - TOL))
                    margin = h_clip - keep * now
                    ok_clip &= bool(np.all(margin >= -TOL))
                    worst = min(worst, float(margin.min()))
                if not ok_clip:
                    counts["fails_clipped"] += 1
                    counts["worst_margin"] = min(counts["worst_margin"], worst)
                    if ok_free:
                        counts["only_unclipped"] += 1
    return counts


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenario", default="navigation")
    parser.add_argument("--episodes", type=int, default=16, help="per gamma")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", action="append", default=[], help="scenario override")
    args = parser.parse_args()
    total = {"solved": 0, "only_unclipped": 0, "fails_clipped": 0, "worst_margin": 0.0, "slack": 0}
    for gamma in (0.2, 0.5, 0.9):
        c = measure(args.scenario, gamma, args.episodes, args.seed, args.set)
        print(
            f"gamma {gamma}: {c['solved']} solved calls, {c['only_unclipped']} hold only "
            f"unclipped, {c['fails_clipped']} fail clipped (worst margin {c['worst_margin']:.3f}); "
            f"{c['slack']} calls needed slack"
        )
        for k in ("solved", "only_unclipped", "fails_clipped", "slack"):
            total[k] += c[k]
        total["worst_margin"] = min(total["worst_margin"], c["worst_margin"])
    print(
        f"total over {3 * args.episodes} episodes: {total['only_unclipped']} of "
        f"{total['solved']} solved calls hold only unclipped; {total['fails_clipped']} fail "
        f"clipped (worst margin {total['worst_margin']:.3f}); {total['slack']} calls needed slack"
    )


if __name__ == "__main__":
    main()
