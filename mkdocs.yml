# The docs site: `make docs` builds it into build/site (`mkdocs build --strict`); `make test` builds it too.
site_name: studio
site_description: Teach an agent to control a system seen through a camera, by pressing arrow keys now and then.
docs_dir: docs
site_dir: build/site
use_directory_urls: false   # build/site opens straight from disk (file://)

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# The flag reference (reference/flags.md) is written at build time from studio's own parsers.
hooks:
  - docs/gen_flags.py

# Not pages: the hook itself and the script that takes the page's picture.
exclude_docs: |
  gen_flags.py
  screenshot.py
  __pycache__/

# A link to a missing page or a missing heading fails the strict build.
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

extra_css:
  - reference/flags.css

markdown_extensions:
  - attr_list
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

nav:
  - Home: index.md
  - Guides:
      - Teaching in the page: guides/teaching.md
      - Scripted teachers: guides/scripted-teachers.md
      - Simulated runs: guides/simulate.md
      - User studies: guides/studies.md
      - Sweeps and reports: guides/sweeps.md
      - Your own env: guides/custom-env.md
      - Tasks, and will yours teach?: guides/tasks.md
      - Evaluation and sessions: guides/eval-and-sessions.md
  - The method: method.md
  - How it is built: design.md
  - Security: security.md
  - Flag reference: reference/flags.md
  - Results: results.md
  - Lab notebook:
      - history/index.md
      - history/pendulum-and-mountain-car.md
      - history/car-racing.md
      - history/orange-selector.md
      - history/robustness.md
      - history/real-time.md
      - history/learner-budget.md
      - history/world-model-target.md
      - history/new-tasks.md
      - history/speed.md
      - history/warm-start.md
