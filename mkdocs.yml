site_name: lstmac
site_description: LSTM-augmented neural-network adaptive control in JAX
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
hooks:
  - tools/docs_hooks.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              # lstmac's docstrings document related arguments together ("plant, setting: ...")
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 3
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.arithmatex
validation:
  omitted_files: info
  absolute_links: info
  unrecognized_links: info
nav:
  - Home: index.md
  - Installation: installation.md
  - "Tutorial: your own plant": tutorial.md
  - Sweeps and clusters: cluster.md
  - How to read the report: reading_the_report.md
  - The method and the paper's errata: method.md
  - Configuration files: configuration.md
  - Training: training.md
  - "The residual input: a compensator that sees the switch": residual.md
  - Controllers: controllers.md
  - The peers and their tuning: peers.md
  - The benchmark: benchmark.md
  - Wing rock: wing_rock.md
  - Saturation: saturation.md
  - Stability: stability.md
  - Remark 1: remark1.md
  - Robustness: robustness.md
  - Performance: performance.md
  - Results:
      - Benchmark tables: benchmark_results.md
      - "Benchmark tables with the learned rows": benchmark_campaign_results.md
      - Bounds: references_results.md
      - "The measured limit: certificates": references_measured_results.md
      - "Both samplings: b747": sampling_b747_limits_results.md
      - "Both samplings: wing rock": sampling_wing-rock_limits_results.md
      - "The training methods over the base laws": methods_results.md
      - "The training methods on wing rock": methods_wing_rock_results.md
      - "The residual input: b747": residual_b747_results.md
      - "The residual input: wing rock": residual_wing_rock_results.md
      - The cluster: cluster_results.md
      - Hostile-user cases: hostile_cases.md
  - Reference:
      - Python API: api.md
      - Config reference: reference/config.md
      - Command line: reference/cli.md
# the pages of the learned comparisons before lstmac compare (learned.py): build artefacts, not in the navigation
not_in_nav: |
  /learned_*_results.md
  /learned_history.md
