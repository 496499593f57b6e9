// Sign in with a username and password (POST /api/session).
import { ApiError, api, type SignedIn } from "../api/client";
import { h } from "../dom";

export function loginPage(done: (me: SignedIn) => Promise<void>): HTMLElement {
  const username = h("input", { name: "username", autocomplete: "username", required: true });
  const password = h("input", {
    name: "password",
    type: "password",
    autocomplete: "current-password",
    required: true,
  });
  const problem = h("p", { class: "problem", role: "alert", "data-testid": "login-problem" });
  const form = h(
    "form",
    { class: "login", "data-testid": "login" },
    h("h1", {}, "forgetrace"),
    h("p", { class: "lead" }, "Workpieces and cranes of the forging shop, live."),
    h("label", {}, "Username", username),
    h("label", {}, "Password", password),
    h("button", { type: "submit" }, "Sign in"),
    problem,
  );
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    problem.textContent = "";
    api
      .signIn(username.value, password.value)
      .then(done)
      .catch((error: unknown) => {
        problem.textContent = error instanceof ApiError ? error.message : String(error);
      });
  });
  return h("div", { class: "login-screen" }, form);
}
