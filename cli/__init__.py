"""The opdsynth command-line interface (installed as `opdsynth_cli`)."""
