# The documentation site: `mkdocs serve` to read it locally, `mkdocs build --strict` to check it
# (tests/test_quality.py runs the strict build, so a broken link or a stale API name fails).
site_name: percorr
site_description: Runtime correction of learning-based perception with preimage perception contracts
docs_dir: docs
strict: true

theme:
  name: material
  font: false  # no web fonts: the site reads the same offline
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - toc.follow

exclude_docs: |
  hooks/

# The figures under benchmarks/ are served at benchmarks/ (the pages link to them there).
hooks:
  - docs/hooks/benchmark_figures.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - CARLA and conventions: carla.md
  - Commands: commands.md
  - Perception, data and contracts: contracts.md
  - Method and guarantees: method.md
  - Results: results.md
  - Search and scale: search-and-scale.md
  - Environment inference: environment.md
  - Benchmarks: benchmarks.md
  - Layout: layout.md
  - Python usage: python.md
  - API reference:
      - api/index.md
      - percorr.runtime: api/runtime.md
      - percorr.contracts: api/contracts.md
      - percorr.types: api/types.md
      - percorr.experiment: api/experiment.md
      - percorr.envs: api/envs.md

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            # Sphinx roles and "::" literal blocks of the docstrings as Markdown (a path from
            # the repository root: run mkdocs there).
            extensions:
              - docs/hooks/griffe_rst.py:RstToMarkdown
            docstring_style: google
            # Types come from the signatures' annotations, not from the docstrings.
            docstring_options:
              warn_missing_types: false
            docstring_section_style: list
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: false
