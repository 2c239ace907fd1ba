# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` (live) or
# `mkdocs build --strict` (into site/; .ci/run builds it so, and any warning fails it).
site_name: blfdsc_jax
site_description: Where the BLF-DSC quadrotor controller's stability conditions hold, and what the closed loop does there.
docs_dir: docs
strict: true
exclude_docs: |
  hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    primary: indigo

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # the home page includes README.md's marked sections (one text, two places)
      base_path: [.]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            heading_level: 2
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - User guide:
      - Python API: guide/python-api.md
      - Parameters: guide/parameters.md
      - Study files: guide/study-files.md
      - Monte-Carlo designs: guide/monte-carlo.md
      - The command line: guide/cli.md
      - CLI reference: guide/cli-reference.md
      - Output directories: guide/output-directories.md
      - Metrics and the result dataset: guide/dataset.md
      - Schemes and the numerical certificate: guide/schemes.md
      - Choosing the step: guide/choosing-steps.md
      - Frontiers: guide/frontiers.md
      - Sensitivities: guide/sensitivities.md
      - Robustness axes: guide/robustness.md
      - Devices: guide/devices.md
      - Scale-out: guide/scale-out.md
      - Compilation cache and program store: guide/cache.md
  - Paper notes:
      - Errata and choices: paper/errata.md
      - Lemma 1: paper/lemma1.md
  - What the studies found: findings.md
  - API reference:
      - The package: api/index.md
      - Model: api/model.md
      - Analysis: api/analysis.md
      - Simulation: api/sim.md
      - Studies: api/study.md
  - Performance: performance.md
  - Design notes: design-notes.md
  - Development: development.md
