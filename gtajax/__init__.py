"""gtajax: Good Time to Ask in JAX."""
