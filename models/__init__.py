"""Shipped model bundles (package data)."""
