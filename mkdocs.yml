site_name: pidjax
site_description: Fast, batched, differentiable PID tuning and evaluation for plants with dead time, in JAX
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

nav:
  - Overview: index.md
  - Architecture: architecture.md
  - User guide:
      - Evaluate and simulate: guide/evaluate.md
      - Tune: guide/tune.md
      - Sweep: guide/sweep.md
      - Constraints: guide/constraints.md
      - Load disturbances: guide/load.md
      - Retune: guide/retune.md
      - "Scale-out: chunks, checkpoints, devices, hosts": guide/scale-out.md
      - Classical rules: guide/rules.md
      - Any linear plant: guide/plants.md
      - From measured data: guide/identify.md
      - "Discrete controllers: sample time, code": guide/discrete.md
      - Models and definitions: guide/models.md
  - Discretisation and precision:
      - How the loop is discretised: notes/discretisation.md
      - Precision: notes/precision.md
      - float32 against float64: float32_safety.md
  - The paper's study:
      - Tables and Figures reproduced: study/paper.md
      - Beyond the paper: study/beyond.md
      - The AMIGO test batch: study/amigo.md
  - Benchmarks: benchmarks.md
  - Tests: testing.md
  - API reference:
      - Evaluation: reference/evaluate.md
      - Plants, delay models and controller: reference/models.md
      - Tuning: reference/tuning.md
      - Identification: reference/identification.md
      - The GA and the refinement: reference/ga.md
      - Rules and the paper's numbers: reference/modules.md
      - "Semi-public: pidjax.internal": reference/internal.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # Sphinx roles in a docstring (:func:`x`) render as literal text and
            # raise no warning; no cross-reference option is turned on for them.
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            docstring_options:
              # The docstrings describe parameters in prose, some several
              # at once ("lower, upper: ..."): griffe's checks that every
              # documented parameter has a type and appears in the signature
              # are off, so that prose builds without warnings.
              warn_missing_types: false
              warn_unknown_params: false
