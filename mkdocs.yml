# The documentation site: .venv/bin/pip install -e '.[docs]' && .venv/bin/mkdocs serve
# CI checks it with: .venv/bin/mkdocs build --strict -d /tmp/site
site_name: apfnav
site_description: APF obstacle avoidance + Lyapunov control for a TurtleBot3 Waffle Pi, as Zenoh services
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# Under docs/ but not pages: the hook's code and the plain-text copy of the last benchmark
# (the JSON files and the pictures are served as they are, and pages link to them).
exclude_docs: |
  hooks/
  bench.md

hooks:
  - docs/hooks/bench_tables.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - def_list
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite

nav:
  - Overview: index.md
  - Using it:
      - Running the stack: running.md
      - Safety under faults: safety.md
      - Rerun and bags: rerun-and-bags.md
      - Deployment and security: deployment.md
  - How it works:
      - Architecture: architecture.md
      - Method and equations: method.md
      - Routes and profiles: routes-and-profiles.md
      - Sensing: sensing.md
      - Fleets: fleets.md
      - ROS 2: ros2.md
  - Contract:
      - About the contract: contract/index.md
      - Layout: contract/layout.md
      - Keys, messages and topology: contract/keys-and-messages.md
      - Time: contract/time.md
      - Corrected equations: contract/equations.md
      - TurtleBot3 facts: contract/turtlebot3.md
      - Scenario files: contract/scenarios.md
      - Obstacle sources: contract/obstacle-sources.md
      - Run summary: contract/summary.md
      - Navigation (in progress): contract/navigation.md
      - ROS 2 mapping: contract/ros2-mapping.md
      - ROS 2 wire format: ros2-wire.md
  - Measured:
      - Performance: performance.md
      - Testing: testing.md
  - Decisions: decisions.md
