"""The `wbv` command line: a thin layer that parses arguments and hands over to the packages."""
