site_name: shimmy_jax
site_description: Differentiable simulation of aircraft nose landing gear shimmy on JAX and Diffrax
repo_name: shimmy_jax
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/weather-night
        name: dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/weather-sunny
        name: light mode

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format
  - pymdownx.arithmatex:
      generic: true

plugins:
  - search
  - mkdocs-jupyter:
      execute: !ENV [SHIMMY_JAX_DOCS_EXECUTE, true]
      include: ["notebooks/*.ipynb"]
      include_source: true
      allow_errors: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false  # several parameters documented on one line
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: false
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Guide:
      - The nose gear model: model.md
      - The model library: models.md
      - Sweeps: sweeps.md
      - Stability: stability.md
      - Limit cycles: cycles.md
      - Criticality: criticality.md
      - Freeplay, friction, dampers: freeplay.md
      - Rollouts and take-off runs: rollout.md
      - Risk under uncertainty: risk.md
      - Gradients and design: optimisation.md
      - Calibration: calibration.md
      - Identification: identification.md
      - The paper, reproduced: reproduction.md
      - Performance: performance.md
      - Architecture: architecture.md
  - Notebooks:
      - Quickstart: notebooks/01_quickstart.ipynb
      - Stability: notebooks/02_stability.ipynb
      - Damper tuning: notebooks/03_damper_tuning.ipynb
      - Freeplay: notebooks/04_freeplay.ipynb
      - Risk: notebooks/05_risk.ipynb
      - Rollouts: notebooks/06_rollout.ipynb
      - Identification: notebooks/07_identification.ipynb
  - API reference:
      - Simulation: reference/simulation.md
      - Sweeps: reference/sweeps.md
      - Models and parameters: reference/models.md
      - Runways: reference/runways.md
      - Stability: reference/stability.md
      - Limit cycles: reference/cycles.md
      - Criticality: reference/criticality.md
      - Rollouts: reference/rollouts.md
      - Risk: reference/risk.md
      - Gradients and design: reference/design.md
      - Identification: reference/identification.md
      - Errors: reference/errors.md
