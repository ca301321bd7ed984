"""``python -m meshmark.pipeline.cli``: the same as the ``meshmark`` console script."""

from meshmark.pipeline.cli import main

if __name__ == "__main__":
    main()
