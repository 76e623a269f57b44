"""Study `classical_models`: see `shimmy_jax/studies/classical_models.py`.

Run as a script (`python studies/classical_models.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only classical_models --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("classical_models"))
