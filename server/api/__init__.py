"""HTTP routers, one per resource. Routes parse, call one store query or one service, answer."""
