site_name: Heron
site_description: Online tuning for particle accelerators, Bayesian optimization with neural-network prior means
docs_dir: docs
site_dir: site
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/reference.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Guides:
      - Operators: operators.md
      - Physicists: physicists.md
      - Deployers: deployers.md
      - Coming from Badger or Xopt: interchange.md
      - The web view: web.md
      - Development: development.md
  - Reference:
      - Run config: reference/config.md
      - Command line: reference/cli.md
      - Run-control PVs: reference/pvs.md
  - Results: results.md
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
