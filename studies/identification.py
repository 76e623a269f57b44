"""Study `identification`: see `shimmy_jax/studies/identification.py`.

Run as a script (`python studies/identification.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only identification --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("identification"))
