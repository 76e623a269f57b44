"""Study `freeplay`: see `shimmy_jax/studies/freeplay.py`.

Run as a script (`python studies/freeplay.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only freeplay --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("freeplay"))
