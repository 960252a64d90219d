site_name: vehicle-estimation
site_description: >-
  Online dual state and parameter estimation of road vehicles: Gymnasium environments, batched Kalman and
  particle filters, highway-env scenarios.
docs_dir: docs
strict: true
# the result files are included into the pages (pymdownx.snippets), not pages of their own
exclude_docs: |
  hooks.py
  results/**/*.md
  results/**/*.json
  results/**/*.csv

# the docstrings' Sphinx roles (:func:`x`) shown as code on the API pages
hooks:
  - docs/hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

nav:
  - Getting started: index.md
  - Environments: environments.md
  - Estimators: estimators.md
  - A realistic world: realistic.md
  - The paper: paper.md
  - Scenario sweeps: sweeps.md
  - Measured logs: logs.md
  - RL tasks: rl.md
  - Performance: performance.md
  - Command line: cli.md
  - Development:
      - development.md
      - Package layout: layout.md
      - Highway-env scenarios: scenarios.md
  - API reference:
      - api/index.md
      - Environments and models: api/vehicle_env.md
      - Estimator core: api/core.md
      - Filters: api/filters.md
      - Analysis: api/analysis.md
      - Applications: api/apps.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            filters: ["!^_"]
            docstring_options:
              # "Returns:" items are "Type: description" (Google style without a named value)
              returns_named_value: false
              warn_unknown_params: false
              warn_missing_types: false

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  # MathJax itself is loaded when a page is viewed; building the site needs no network
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: warn
