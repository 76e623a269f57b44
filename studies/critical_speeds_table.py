"""Study `critical_speeds_table`: see `shimmy_jax/studies/critical_speeds_table.py`.

Run as a script (`python studies/critical_speeds_table.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only critical_speeds_table --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("critical_speeds_table"))
