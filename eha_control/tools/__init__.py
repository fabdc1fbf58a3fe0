"""The command-line tools behind ./eha.sh (their parsers in `commands`, one module per subcommand)."""

__all__ = ["bench", "can_ab", "can_cost", "can_run", "cases", "cli", "commands", "coverage", "errors", "executables",
           "executor", "graph", "identify", "layout", "live_probe", "montecarlo", "netns", "param", "plots", "registry",
           "remote", "replay", "report", "robustness", "topic", "tune"]
