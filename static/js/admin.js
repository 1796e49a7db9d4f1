// Admin page: add users, change roles, disable accounts, reset passwords; the signed-in user's API tokens.

import { api, el } from "./api.js";

const DATA = JSON.parse(document.getElementById("page-data").textContent);
const $ = (sel) => document.querySelector(sel);
const announce = (text) => { $("#sr-live").textContent = text; };
const when = (iso) => (iso ? new Date(iso).toLocaleString() : "never");

async function patchUser(user, change) {
  try {
    await api.patch(`/api/users/${user.id}`, { version: user.version, ...change });
    announce(`${user.name} updated`);
  } catch (err) {
    // A 409 means someone else changed the user: show the message and the current state.
    announce(`${user.name}: ${err.message}`);
    alert(err.message);
  }
  loadUsers();
}

function userRow(user) {
  const role = el("select", { "aria-label": `role of ${user.name}`, onchange: (ev) => patchUser(user, { role: ev.target.value }) },
    DATA.roles.map((r) => el("option", { value: r, selected: r === user.role, text: r })));
  const active = el("input", { type: "checkbox", checked: user.active, "aria-label": `${user.name} may sign in`,
    onchange: (ev) => patchUser(user, { active: ev.target.checked }) });
  const password = el("input", { type: "password", minlength: "8", placeholder: "new password", "aria-label": `new password for ${user.name}`, autocomplete: "new-password" });
  const setPassword = el("button", { type: "button", text: "Set", onclick: () => {
    if (password.value.length < 8) { alert("a password needs at least 8 characters"); return; }
    patchUser(user, { password: password.value });
  } });
  return el("tr", {}, el("td", { text: user.name }), el("td", {}, role), el("td", {}, active),
    el("td", {}, password, " ", setPassword), el("td", { text: when(user.created_at) }));
}

async function loadUsers() {
  if (DATA.me.role !== "admin") { $("#user-rows").replaceChildren(el("tr", {}, el("td", { colspan: "5", class: "muted", text: "only admins see the users" }))); return; }
  const users = await api.get("/api/users");
  $("#user-rows").replaceChildren(...users.data.map(userRow));
}

async function loadTokens() {
  const tokens = await api.get("/api/auth/tokens");
  $("#token-rows").replaceChildren(...tokens.map((t) => el("tr", {},
    el("td", { text: t.name }), el("td", {}, el("code", { text: `${t.prefix}…` })), el("td", { text: when(t.created_at) }),
    el("td", { text: when(t.last_used_at) }),
    el("td", {}, el("button", { type: "button", text: "Revoke", "aria-label": `revoke token ${t.name}`, onclick: async () => {
      await api.del(`/api/auth/tokens/${t.id}`); announce(`token ${t.name} revoked`); loadTokens();
    } })))));
}

$("#add-user").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const f = new FormData(ev.target);
  const body = { name: f.get("name"), role: f.get("role") };
  if (f.get("password")) body.password = f.get("password");
  try {
    const out = await api.post("/api/users", body);
    $("#add-result").textContent = body.password ? `added ${out.user.name}` : `added ${out.user.name}; password (shown once): ${out.password}`;
    ev.target.reset();
    loadUsers();
  } catch (err) { $("#add-result").textContent = err.message; }
});

$("#add-token").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const out = await api.post("/api/auth/tokens", { name: new FormData(ev.target).get("name") || "script" });
  $("#token-result").replaceChildren("New token (copy it now; it is not shown again): ", el("code", { text: out.token }));
  loadTokens();
});

loadUsers();
loadTokens();
