"""One router per resource; `app.web.routes` lists them."""
