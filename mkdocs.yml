site_name: plumefleet
site_description: >-
  A simulated quadrotor fleet that finds the source of an air-pollution plume over MAVLink
docs_dir: docs
theme:
  name: material
  features:
    - content.code.copy
    - navigation.top
# the home page is README.md, the benchmark page benchmarks/RESULTS.md (see the hooks)
hooks:
  - mkdocs_hooks.py
watch:
  - README.md
  - benchmarks/RESULTS.md
  - benchmarks/results
  - gcs/planners
  - protocol/bus.py
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Flying real autopilots: flying-real-autopilots.md
  - Planners: planners.md
  - Faults and security: faults-and-security.md
  - Performance: performance.md
  - Benchmark results: benchmarks.md
  - Flight records and replay: flight-records.md
  - Design: design.md
  - API:
      - Planners: api/planners.md
      - Bus: api/bus.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - attr_list
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
# every broken link or anchor fails `mkdocs build --strict`
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
