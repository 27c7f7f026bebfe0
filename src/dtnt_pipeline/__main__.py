"""`python -m dtnt_pipeline ...` (and `torchrun -m dtnt_pipeline ...`): the `dtnt` command line."""

from dtnt_pipeline.cli import main

if __name__ == "__main__":
    main()
