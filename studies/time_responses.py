"""Study `time_responses`: see `shimmy_jax/studies/time_responses.py`.

Run as a script (`python studies/time_responses.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only time_responses --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("time_responses"))
