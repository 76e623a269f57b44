"""Study `stability_maps`: see `shimmy_jax/studies/stability_maps.py`.

Run as a script (`python studies/stability_maps.py --out DIR [--quick] [--force]`) or as
`shimmy-jax reproduce --only stability_maps --out DIR`.
"""

from shimmy_jax.cli import study_script

if __name__ == "__main__":
    raise SystemExit(study_script("stability_maps"))
