"""Initial conditions of the authors' navigation episodes (seeds 42, 43, ...): starts, goals and
D_s of every robot, one JSON line per episode. Usage: authors_inits.py EPISODES N_ROBOTS."""

import json
import pathlib
import sys
import warnings

warnings.filterwarnings("ignore")
REF = pathlib.Path(__file__).resolve().parents[3] / "shared/reference-code"


def main() -> None:
    episodes, n = int(sys.argv[1]), int(sys.argv[2])
    sys.path[:0] = [str(REF / "learning_adaptive_safety"), str(REF / "tools")]
    import harness_ref

    env = harness_ref.build_env(REF / "learning_adaptive_safety", "particle-env-auto-simple-v1")
    for e in range(episodes):
        env.reset(seed=42 + e, options={"n_agents": n})
        agents = env.unwrapped.agents
        print(
            json.dumps(
                {
                    "states": [a.state.tolist() for a in agents],
                    "goals": [a.goal.tolist() for a in agents],
                    "Ds": [float(a.Ds) for a in agents],
                }
            )
        )


if __name__ == "__main__":
    main()
