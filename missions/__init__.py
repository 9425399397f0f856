"""Mission files shipped with ilc-companion (installed as the package data ilc_companion.mission_files)."""
