"""The web shell: the app factory, the router list, the dependencies, the HTML pages and how errors answer."""
