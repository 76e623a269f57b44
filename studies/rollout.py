"""Study `rollout`: see `shimmy_jax/studies/rollout.py`.

Run as a script (`python studies/rollout.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only rollout --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("rollout"))
