"""Layer 5, figures of the results of the layers below."""
