"""HTTP routes: they only translate HTTP to fleet and store calls."""
