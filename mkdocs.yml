# The user guide: `make docs` builds it into build/site with warnings as errors (mkdocs build --strict).
# mkdocs-material: the pages stay plain Markdown (as docs/*.md already were), one YAML file, and a strict mode that
# fails on a broken link or a page left out of the nav. Generated pages (the command reference, the changelog, the
# pictures of benchmarks/results/) come from scripts/docs_hooks.py at every build.
site_name: opdsynth
site_description: Synthetic training data of openable parts, rendered with SAPIEN on the CPU, and an OpdRcnn trainer
docs_dir: docs
site_dir: build/site
use_directory_urls: false
strict: true
hooks:
  - scripts/docs_hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - How-to:
      - Your PartNet-Mobility data: how-to/partnet-mobility.md
      - Scenes of several objects: how-to/scenes.md
      - Randomised looks: how-to/randomized-looks.md
      - Training on a CPU or a GPU: how-to/training.md
      - Scale with Ray or Slurm: how-to/scale.md
      - Reading the output with OPD's and OPDMulti's code: how-to/opd-code.md
  - Reference:
      - Commands and options: reference/cli.md
      - Dataset format: dataset_format.md
      - Changelog: changelog.md
  - Architecture: architecture.md
  - Benchmarks:
      - Measurements and history: benchmarks/index.md
      - Learning on a CPU: benchmarks/learning_cpu.md
      - Rendering cost and scaling: scaling.md
      - Randomised looks, cost: realism.md
      - A renderer's first frame: first_frame.md
