"""The report's sections, one module each; every section is a function returning its markdown."""
