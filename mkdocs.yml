site_name: graphmocap
site_description: 6-DoF rigid-body tracking from one-dimensional (linear) cameras with GTSAM factor graphs
docs_dir: docs
exclude_docs: |
  snippets/
strict: true
validation:
  links:
    not_found: warn
    anchors: warn # a link to a missing heading fails the strict build
    unrecognized_links: warn

theme:
  name: material
  font: false # no web fonts: the site builds and reads offline
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # `--8<-- "examples/x.py"` includes a file from the repository root; a missing file fails the build.
      # docs/snippets/ holds stand-ins for CONTRIBUTING.md and CHANGELOG.md (top-level files written on
      # other branches), found only where the repository root has no such file.
      base_path:
        - !relative $config_dir
        - !relative $config_dir/docs/snippets
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - CLI: cli.md
  - Library: library.md
  - Take and result formats: formats.md
  - Configuration: configuration.md
  - Methods: methods.md
  - Live (LSL): live.md
  - Studies (Dask): studies.md
  - Real data:
      - real-data.md
      - Lighthouse: lighthouse.md
      - Point markers: points.md
      - Calibration and NDI files: calibration.md
      - Timed planes: timed-planes.md
  - Results:
      - results.md
      - Portability: portability.md
  - API reference: api.md
  - Architecture:
      - architecture.md
      - The engine split: layout.md
  - Contributing: contributing.md
  - Changelog: changelog.md
