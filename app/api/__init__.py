"""One router per resource; `app.routes` lists them."""
