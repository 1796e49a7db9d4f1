// Sign in through the JSON API, then go back to the page that asked for it.

import { api } from "./api.js";

const DATA = JSON.parse(document.getElementById("page-data").textContent);
const form = document.getElementById("login-form");
const status = document.getElementById("login-status");

form.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = new FormData(form);
  status.textContent = "signing in…";
  try {
    await api.post("/api/auth/login", { name: f.get("name"), password: f.get("password") });
    // Only a path on this server: an open redirect would send a fresh session elsewhere.
    const next = DATA.next && DATA.next.startsWith("/") && !DATA.next.startsWith("//") ? DATA.next : "/";
    location.assign(next);
  } catch (err) {
    status.textContent = err.message;
    form.password.select();
  }
});
