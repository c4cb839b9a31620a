"""Train a residual (or pure-RL) Stable-Baselines3 agent on a complementarity-gym env.

A thin entry point: the options and the logic live in :mod:`agents.training`.

    python train.py --env TwoLinkFloor --algo ppo --mode residual --mismatch payload \\
        --randomize --timesteps 500000
    python train.py --help
"""

from agents.training import main

if __name__ == "__main__":
    raise SystemExit(main())
