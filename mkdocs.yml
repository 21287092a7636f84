# API reference and guides: pip install -e ".[docs]" && mkdocs build --strict  (site in site/)
site_name: pembjax
site_description: Differentiable JAX simulator for pile-supported embankments
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
hooks:
  - docs/hooks/results.py
exclude_docs: |
  hooks/
nav:
  - Home: index.md
  - Guides:
      - The main job: guides/reproduce.md
      - Calibrate against your biaxial tests: guides/calibrate.md
      - Run a PSE case and open it in ParaView: guides/pse-case.md
      - Fit the arching model to your efficacy data: guides/arching-fit.md
      - Sweep parameters: guides/sweeps.md
      - Run a grid on a cluster: guides/cluster.md
  - Scripting quickstart (DEM): quickstart-dem.md
  - Arching models: arching.md
  - Commands: commands.md
  - What pembjax checks: checks.md
  - Results: results.md
  - Architecture: architecture.md
  - API reference:
      - pembjax.dem: api/dem.md
      - pembjax.arching: api/arching.md
      - pembjax.samples: api/samples.md
      - pembjax.scenes: api/scenes.md
      - pembjax.calibrate: api/calibrate.md
      - pembjax.output: api/output.md
      - precision, runtime, stores, errors, parallel, peers: api/misc.md
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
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
            heading_level: 2
            members_order: source
            filters: ["!^_"]
