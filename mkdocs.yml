site_name: ddid_jax
site_description: Data-driven inverse dynamics of human motion (Lv, Chai & Xia 2016) in JAX
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
markdown_extensions:
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Notebooks:
      - Quick start: notebooks/01_quickstart.ipynb
      - Motion editing: notebooks/02_motion_editing.ipynb
      - Foot-skate filtering: notebooks/03_foot_skate_filtering.ipynb
      - Your own OpenSim data: notebooks/04_bring_your_own_opensim_data.ipynb
      - Gallery: notebooks/05_gallery.ipynb
      - Your own kinematics: notebooks/06_your_own_kinematics.ipynb
  - API reference:
      - Public API: api/api.md
      - Your own recording: api/estimate.md
      - The MAP solver: api/solver.md
      - The prior: api/prior.md
      - Dynamics: api/dynamics.md
      - Body models: api/model.md
      - Contact: api/contact.md
      - Evaluation: api/evaluation.md
      - Baselines: api/baselines.md
      - Motion editing: api/edit.md
      - Simulated control: api/control.md
      - Preprocessing: api/preprocess.md
      - Synthetic motion: api/synth.md
      - Files: api/io.md
      - Kinematics, rendering, configuration: api/misc.md
