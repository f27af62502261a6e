# The ehas documentation site: `make docs` builds it with `mkdocs build --strict` (a warning
# fails the build).  MkDocs Material rather than Sphinx: the pages are Markdown, as the
# theory pages and the README are; mkdocstrings renders the numpydoc docstrings; mkdocs-jupyter
# renders the notebooks with the outputs of the test run; and awesome-pages builds the
# navigation from the folders, so a page added under docs/howto/ or docs/design/ appears
# without editing this file (and cannot break the strict build by being left out).
site_name: ehas
site_description: Workbench for electro-hydraulic active suspension control
docs_dir: docs
site_dir: build/site
strict: true
repo_url: null
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
  palette:
    - scheme: default
hooks:
  - tools/docs_hooks.py
plugins:
  - search
  - awesome-pages:
      strict: false
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [build/api-src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: false
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
