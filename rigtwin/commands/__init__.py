"""One module per ``rigtwin`` subcommand; each exposes ``build_parser()`` and
``main(argv=None) -> int``, reports errors through ``_common.run_reporting_errors`` and imports
its machinery when it runs (so ``rigtwin --help`` stays fast)."""
