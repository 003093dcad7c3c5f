"""Services between the routes and the store: adaptation (serving a trained model) and
training jobs. A service may use the store and learning; the store uses neither."""
