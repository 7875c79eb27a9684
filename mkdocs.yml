site_name: oasmc-gym
site_description: Gymnasium environments, reference controllers and a benchmark for comparing reinforcement learning with robust control (LQR, SMC, OASMC), on a Rust core.
repo_name: oasmc-gym
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  course/solutions/*.md
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocs-jupyter:
      include: ["course/*.py", "course/solutions/*.py"]
      # The solutions are executed, so the site shows their figures; the students' versions are
      # shown as they are handed out (the tests execute both).
      execute: true
      execute_ignore: ["course/[0-9][0-9]_*.py", "notebooks/[0-9][0-9]_*.py"]
      allow_errors: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          options:
            docstring_style: google
            docstring_options:
              # "lam, k1, phi: the SMC part" documents several parameters in one entry.
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Theory to code: theory.md
  - Errata: errata.md
  - The benchmark: benchmark.md
  - Extending: extending.md
  - Course:
      - course/README.md
      - "Lab 1: plants and disturbance": course/01_plants_and_disturbance.py
      - "Lab 2: LQR": course/02_lqr.py
      - "Lab 3: sliding surfaces": course/03_sliding_surfaces.py
      - "Lab 4: boundary layers and OASMC": course/04_boundary_layer_and_oasmc.py
      - "Lab 5: RL against OASMC": course/05_rl_against_oasmc.py
      - Solutions:
          - course/solutions/01_plants_and_disturbance.py
          - course/solutions/02_lqr.py
          - course/solutions/03_sliding_surfaces.py
          - course/solutions/04_boundary_layer_and_oasmc.py
          - course/solutions/05_rl_against_oasmc.py
  - API reference: api.md
