"""cli: the ``muscleplan`` command line (entry point ``cli.main:main``; ``muscleplan --help``)."""
