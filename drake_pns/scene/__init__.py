"""Drake scenes: models, builders, property application, visualisation, physics checks.
Nothing in this package imports torch."""
