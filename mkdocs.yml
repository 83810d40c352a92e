site_name: sb3-driqn
site_description: Distributionally robust implicit quantile networks (IQN, DRIQN) for Stable-Baselines3, with a USV navigation simulator under observational noise
repo_url: https://github.com/sb3-driqn/sb3-driqn
edit_uri: ""
docs_dir: docs
strict: true

theme:
  name: material
  font: false  # system fonts: no request to Google Fonts (the site reads the same offline)
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Architecture: architecture.md
  - Simulator: simulator.md
  - Noise: noise.md
  - IQN: iqn.md
  - DRIQN: driqn.md
  - Stable learning: stability.md
  - Training speed: speed.md
  - Groups without labels: grouping.md
  - Evaluation: evaluation.md
  - Results: results.md
  - "Table 1 at 0.4": table1-level0.4.md
  - "Table 1 at 0.2": table1-level0.2.md
  - "Table 2: four noise types": table2.md
  - "Table 3: DRIQN-W": table3.md
  - "DRO study: gaussian + poisson 0.6": dro-study-gp0.6.md
  - "DRO study: rare, hard condition": dro-study-rare-hard.md
  - "What DRO changes here": dro.md
  - CLI reference: cli.md
  - Checkpoints and resume: checkpointing.md
  - Errors: errors.md
  - Ray cluster: ray.md
  - API reference: api.md

extra_css:
  - stylesheets/extra.css

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [., envs]
          options:
            docstring_style: sphinx
            docstring_options:
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            members_order: source
            heading_level: 3
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
  - pymdownx.tabbed:
      alternate_style: true
  - pymdownx.arithmatex:
      generic: true

validation:
  nav:
    omitted_files: info
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: info
    unrecognized_links: info
