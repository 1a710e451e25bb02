# The documentation site: `make docs` builds it into site/ (docs/decisions/docs.md says why it is
# built this way). Its pages are docs/site/; the Decisions and Results sections are made by
# docs/hooks.py from docs/decisions/ and the committed docs/results/<experiment>/report.md, and
# appended to the navigation below.
site_name: keyframe_lfd
site_description: >-
  Keyframe learning from demonstration with self-improvement guided by learned goal models
  (Akgun & Thomaz).
docs_dir: docs/site
site_dir: site
strict: true  # a warning (broken link, missing reference, unparsable docstring) fails the build

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false  # system fonts: the site loads nothing from elsewhere (offline, no tracking)
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
  palette:
    scheme: default
    primary: indigo

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - pymdownx.highlight
  - pymdownx.superfences
  - toc:
      permalink: true
      # GitHub's heading anchors, which the decision files link each other by
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            extensions:
              - griffe_sphinx  # "#:" comments document attributes
              - docs/hooks.py:SphinxRoles
            filters: public  # a module's __all__
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: false
            heading_level: 1  # the module is the page's title

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The command line: command-line.md
  - Tutorials:
      - Reproduce the paper: tutorials/reproduce-the-paper.md
      - Your own robot: tutorials/your-own-robot.md
      - Teach a skill by demonstration: tutorials/teach.md
      - Your own skill: tutorials/your-own-skill.md
      - Choosing a method: tutorials/choosing-a-method.md
      - Gymnasium, LeRobot and Rerun: tutorials/gymnasium-lerobot-rerun.md
      - Meta-World: tutorials/metaworld.md
  - LeRobot datasets: lerobot.md
  - The paper in the code: paper-map.md
  - Development: development.md
  - API reference:
      - api/index.md
      - hmm: api/hmm.md
      - models: api/models.md
      - improve: api/improve.md
      - map_update: api/map_update.md
      - environment: api/environment.md
      - teach: api/teach.md
      - perception: api/perception.md
      - dataset: api/dataset.md
      - layout: api/layout.md
      - run: api/run.md
      - experiments: api/experiments.md
      - backends: api/backends.md
      - sim: api/sim.md
      - baselines: api/baselines.md
      - gym: api/gym.md
      - export: api/export.md
      - recording: api/recording.md
      - backends.metaworld: api/metaworld.md
  # - Results, Decisions: appended by docs/hooks.py
