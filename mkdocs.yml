# The documentation site: `mkdocs build --strict` (tests/test_docs.py builds it on every test run).
#
# Why these tools (docs/design.md, "The documentation site"): mkdocs-material for the pages, and
# mkdocstrings-python for the API, which reads the packages statically with griffe (nothing is
# imported or compiled for the API pages). The docstrings are Sphinx field lists
# (`:param x:`, `:return:`, `:raises E:`, docs/design.md#style after stable-baselines3), hence
# docstring_style: sphinx; their reST roles (:class:`~a.b`) become links by docs/griffe_roles.py.
#
# Strict: every warning fails the build. Warnings are raised for a link to a missing page or
# anchor (validation below), an unresolved cross-reference ([text][identifier] and the roles),
# a griffe complaint about a docstring (e.g. a :param: for a parameter that does not exist), a
# public function, class or method without a docstring (docs/hooks.py: a public member without
# one would be hidden by show_if_no_docstring: false, so the hook names it instead), and a
# generated section (CLI reference, env cards) whose source no longer matches (docs/hooks.py), and
# a table of results that differs from what the result files generate (docs/generate.py).
site_name: nsmooth
site_description: >-
  Gymnasium benchmark of Han & Lee (IEEE TIE 2014): nonsmooth plants with a prescribed-performance
  funnel, the paper's BLF-DSC controllers and RL baselines.
copyright: MIT licence; cite Han & Lee, IEEE TIE 61(12), 2014 (CITATION.cff)
strict: true
docs_dir: docs
exclude_docs: |
  hooks.py
  griffe_roles.py
  generate.py
  __pycache__/

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      toggle: {icon: material/weather-night, name: Dark}
    - scheme: slate
      toggle: {icon: material/weather-sunny, name: Light}

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true      # a missing included file (a leaderboard) fails the build

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            scoped_crossrefs: true      # :data:`OBS` in nsmooth_envs.task means nsmooth_envs.task.OBS
            extensions:
              - docs/griffe_roles.py
            show_if_no_docstring: true  # constants without one are shown with their value; docs/hooks.py fails the build for a function, class or method without one
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - The comparison: compare.md
  - Environments:
      - envs/index.md
      - BLFPendulum-v0: envs/BLFPendulum-v0.md
      - BLFScorbot-v0: envs/BLFScorbot-v0.md
  - Controllers: controllers.md
  - Benchmark:
      - benchmark/index.md
      - Pendulum leaderboard: benchmark/pendulum.md
      - Scorbot leaderboard: benchmark/scorbot.md
      - Your controller on the leaderboard: your-controller.md
  - RL baselines: rl.md
  - Sweeps: sweeps.md
  - CLI reference: cli.md
  - Performance: performance.md
  - The model: model.md
  - Reading the paper: paper.md
  - Design: design.md
  - API reference:
      - api/index.md
      - nsmooth_envs: api/nsmooth_envs.md
      - controllers: api/controllers.md
      - agents: api/agents.md
