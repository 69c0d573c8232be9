# The docs site: `make docs` builds it into site/ (tests/test_docs.py builds it with --strict).
site_name: neural-samm
site_description: Inverse reinforcement learning under state-adversarial perturbations, in PyTorch
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Getting started: index.md
  - Concepts: concepts.md
  - Equations: equations.md
  - The paper grid: paper_grid.md
  - Environments and deep experts: environments.md
  - Learned features: neural.md
  - How-tos: howto.md
  - Config reference: config.md
  - Reliability: reliability.md
  - Misuse cases: misuse.md
  - Results: results.md
  - API reference: api.md
  - Changes: changes.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            # the docstrings document related arguments together ("low, high: ...") and
            # leave some types to the signature
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            heading_level: 3
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  # docs/index.md takes the README's intro, commands and tour from its section markers, so
  # they are written once
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
