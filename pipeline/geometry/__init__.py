"""Shared geometry core: mesh topology, quantities, operators. Imports no stage."""
