"""``python -m handtool.cli``: the same as the ``handtool`` command."""

if __name__ == "__main__":
    from . import main

    raise SystemExit(main())
