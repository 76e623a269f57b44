"""Study `fig4_amplitude_vs_speed`: see `shimmy_jax/studies/fig4_amplitude_vs_speed.py`.

Run as a script (`python studies/fig4_amplitude_vs_speed.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only fig4_amplitude_vs_speed --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("fig4_amplitude_vs_speed"))
