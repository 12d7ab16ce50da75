site_name: ddpg_jax
site_description: Functional JAX DDPG for continuous control, checked number for number against a PyTorch reference
docs_dir: docs
strict: true
exclude_docs: |
  hooks/


theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - toc.follow

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - The command line: cli.md
      - From Python: python.md
      - Many seeds and the device loop: many-seeds.md
      - Environments: environments.md
      - Sweeps: sweeps.md
      - Checkpoints and resume: checkpoints.md
      - Robustness and randomization: robustness.md
      - Parity with PyTorch: parity.md
  - API reference: api.md
  - Design: design.md
  - Benchmarks: benchmarks.md
  - Testing: testing.md

hooks:
  - docs/hooks/api_reference.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_root_heading: true
            show_root_full_path: false
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3
            docstring_options:
              warn_missing_types: false

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true

validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
