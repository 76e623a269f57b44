"""Study `criticality`: see `shimmy_jax/studies/criticality.py`.

Run as a script (`python studies/criticality.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only criticality --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("criticality"))
