site_name: uvms_jax
site_description: A differentiable, batched JAX simulator of an underwater vehicle-manipulator system
docs_dir: docs
site_dir: site
strict: true
nav:
  - Home: index.md
  - Reproducing Section 4: reproduction.md
  - The model: model.md
  - Reading notes on the paper: NOTES.md
  - The closed loop: closed_loop.md
  - Trajectories: trajectories.md
  - Running uvms-sim: running.md
  - Sweeps: sweeps.md
  - Tuning: tuning.md
  - Actuators and presets: actuators.md
  - Joint stops, export and animation: stops_export.md
  - Against water (uvms-identify): against_water.md
  - Scaling out: scaling.md
  - Speed: speed.md
  - Layout: layout.md
  - API reference:
      - uvms_jax: api/uvms_jax.md
      - kinematics: api/kinematics.md
      - dynamics: api/dynamics.md
      - observer: api/observer.md
      - control: api/control.md
      - simulation: api/simulation.md
      - integrators: api/integrators.md
      - actuators: api/actuators.md
      - presets: api/presets.md
      - export: api/export.md
      - data: api/data.md
      - identify: api/identify.md
      - sweeps: api/sweeps.md
      - tuning: api/tuning.md
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            show_if_no_docstring: true
            heading_level: 2
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
