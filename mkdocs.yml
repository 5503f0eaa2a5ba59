# The documentation site: `make docs` builds it into site/ (`mkdocs build
# --strict`, as tests/test_docs.py does: a broken link or a missing page
# fails), `make docs-serve` serves it while you edit.
site_name: palro
site_description: Teach, learn and act for humanoid robots over an Eclipse Zenoh bus
docs_dir: docs
# The hook makes the CLI reference, the bus contract and the bench pages at
# build time (docs/hooks/palro_docs.py); it is not a page.
hooks:
  - docs/hooks/palro_docs.py
exclude_docs: |
  hooks/
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  # A page left out of the navigation is reported, not an error: it still builds.
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - How-to:
      - Using palro, step by step: usage.md
      - Installing: how-to/install.md
      - A real robot (Dynamixel): hardware.md
      - Voice: how-to/voice.md
      - Many machines: how-to/many-machines.md
      - The secure bus: how-to/secure.md
      - Containers: how-to/containers.md
      - Tests and the fast loop: contributing.md
  - Reference:
      - CLI: reference/cli.md
      - Bus contract: reference/bus.md
      - Robot model: reference/robot-model.md
  - Design notes:
      - Where things live: layout.md
      - RNNPB: rnnpb.md
      - Q-learning coordinator: coordinator.md
      - Choreographies: choreo.md
      - Voice listener: voice.md
      - Live view: view.md
      - Real-time control: realtime.md
  - Benchmarks:
      - Results: benchmarks.md
      - Robot on the bus: bench/robot.md
      - RNNPB: bench/rnnpb.md
      - Generator stream: bench/generator.md
      - Playing on the robot: bench/act.md
      - Q-learning coordinator: bench/coordinator.md
      - Voice: bench/voice.md
      - Scale: bench/scale.md
      - Live view: bench/viewer.md
      - Soak: bench/soak.md
      - Many clients: bench/load.md
