"""Study `risk`: see `shimmy_jax/studies/risk.py`.

Run as a script (`python studies/risk.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only risk --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("risk"))
