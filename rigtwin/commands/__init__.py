"""One module per ``rigtwin`` subcommand; each exposes ``main(argv=None) -> int``."""
