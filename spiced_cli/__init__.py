"""The `spiced` command line: thin commands that parse, load a spec, call one function, print."""
