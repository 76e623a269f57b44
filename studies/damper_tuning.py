"""Study `damper_tuning`: see `shimmy_jax/studies/damper_tuning.py`.

Run as a script (`python studies/damper_tuning.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only damper_tuning --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("damper_tuning"))
