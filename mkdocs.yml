site_name: nlosnet
site_description: Non-line-of-sight imaging in Python
docs_dir: docs
site_dir: site
strict: true
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - Concepts: concepts.md
  - Architecture: architecture.md
  - How-to:
      - Simulate, train, scale out: howto/simulate.md
      - Bring your own capture: howto/formats.md
      - Choose a method: howto/choose.md
      - Deploy with onnxruntime: howto/deploy.md
  - Command-line and Python reference: usage.md
  - Gallery: gallery.md
  - Model card: model_card.md
  - Model history: model_history.md
  - API reference:
      - baselines: api/baselines.md
      - nlosnet: api/nlosnet.md
      - eval: api/eval.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 2
