"""Stubs generated from proto/ati/v1/ati.proto by generate.py; do not edit."""
