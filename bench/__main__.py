"""`python -m bench`: the `bench` command line (:func:`bench.cli.main`); exit status its return."""

from bench.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
