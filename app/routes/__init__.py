"""One module of routes per resource; each route validates, calls the store or the model, returns a schema."""
