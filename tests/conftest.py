"""Test-wide setup.

This folder is on sys.path, so suites share helpers such as ``bundle_factory``; every test
file has a unique basename (pytest's default import mode needs it).
"""
