// The top bar's sign-out button.

import { api } from "./api.js";

const button = document.getElementById("logout-btn");
if (button) {
  button.addEventListener("click", async () => {
    try { await api.post("/api/auth/logout"); } catch { /* signed out already */ }
    location.assign("/login");
  });
}
