"""Policy selection (Eq. 2-10, the selectors, the decision) and the bundle it writes."""
