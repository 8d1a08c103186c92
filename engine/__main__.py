import sys

try:
    from .cli import main

    status = main()
except KeyboardInterrupt:  # Ctrl-C before the command's own handling (importing, parsing): the same one line
    print("interrupted", file=sys.stderr)
    status = 130
sys.exit(status)
