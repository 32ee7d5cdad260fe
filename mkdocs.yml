# The documentation site: `make docs` builds it into site/ (mkdocs build --strict).
# README.md is the home page and CHANGELOG.md, tests/README.md and the result reports are
# pages, read from the repository by docs/hooks.py; the API pages come from the docstrings.
site_name: eahrl
site_description: >-
  Energy-aware hierarchical RL for search-and-rescue delivery drones: JAX simulator, agents,
  battery predictor
docs_dir: docs
site_dir: site
strict: true
# pages as page.html: site/ browses from the disk, without a server
use_directory_urls: false

exclude_docs: |
  *.py
  __pycache__/

hooks:
  - docs/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Architecture: architecture.md
  - Environment: environment.md
  - Wind: wind.md
  - Families of missions: family.md
  - Energy and battery: battery_and_energy.md
  - The method: hrl.md
  - RL core: rl.md
  - Reproducing: reproduce.md
  - Deploying an agent: deploy.md
  - Results:
      - The paper's protocol: results/paper/report.md
      - Ablations: results/ablations/ablations.md
  - Python API:
      - api/index.md
      - eahrl.envs: api/envs.md
      - eahrl.sim: api/sim.md
      - eahrl.agents: api/agents.md
      - eahrl.energy: api/energy.md
      - eahrl.battery: api/battery.md
      - eahrl.planner: api/planner.md
      - eahrl.telemetry: api/telemetry.md
  - Test suite: tests/README.md
  - Changelog: CHANGELOG.md

theme:
  name: material
  font: false  # system fonts: the site loads nothing from elsewhere
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.inlinehilite
  # GitHub's two-space nested lists
  - mdx_truly_sane_lists:
      nested_indent: 2

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            # a Returns section is one prose paragraph, the tuple's parts named in it
            docstring_options:
              returns_multiple_items: false
            extensions:
              - docs/griffe_sphinx_roles.py:SphinxRoles
            show_source: false
            show_if_no_docstring: true
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            signature_crossrefs: true
