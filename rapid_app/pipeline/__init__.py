"""The data-collection loop (spec Algorithm 5) and its work plan."""
