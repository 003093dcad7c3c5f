"""HTTP routers, one per resource. Routes parse, call one store function, answer."""
