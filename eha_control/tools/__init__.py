"""The command-line tools behind ./eha.sh: run, cases, report, replay, bench."""
