# The documentation site: `mkdocs serve` to read it, `mkdocs build --strict --site-dir DIR`
# to build it (.ci/run builds it into a temporary folder). Needs the `docs` extra.
site_name: steptrack
site_description: Track animals and estimate their keypoints from one first-frame box (STEP), on a CPU
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - User guide:
      - Tracking: tracking.md
      - Outputs: outputs.md
      - Your own data: own-data.md
      - Training: training.md
      - Many videos: batch.md
      - Live tracking: live.md
      - Closed loop: closed-loop.md
      - Cameras: cameras.md
      - Shipped models: models.md
      - Benchmarks: benchmarks.md
      - Rigs: rigs.md
      - Reliability: reliability.md
  - Architecture: architecture.md
  - Changelog: changelog.md
