// The forgetrace single-page app: hash routes, a navigation bar that shows each role only the
// pages it may use, and the login page whenever the session ends.
import "./style.css";
import { api, atLeast, whenSignedOut, type Role } from "./api/client";
import type { Context, Page } from "./app";
import { clear, h } from "./dom";
import { camerasPage } from "./pages/cameras";
import { cranesPage } from "./pages/cranes";
import { errorsPage } from "./pages/errors";
import { eventsPage } from "./pages/events";
import { loginPage } from "./pages/login";
import { mapPage } from "./pages/map";
import { reportsPage } from "./pages/reports";
import { workpiecesPage } from "./pages/workpieces";

interface Route {
  path: string;
  title: string;
  page: Page;
  least: Role;
}

const ROUTES: Route[] = [
  { path: "map", title: "Live map", page: mapPage, least: "viewer" },
  { path: "replay", title: "Time travel", page: mapPage, least: "viewer" },
  { path: "errors", title: "Errors", page: errorsPage, least: "viewer" },
  { path: "workpieces", title: "Workpieces", page: workpiecesPage, least: "viewer" },
  { path: "cranes", title: "Cranes", page: cranesPage, least: "viewer" },
  { path: "events", title: "Event log", page: eventsPage, least: "viewer" },
  { path: "cameras", title: "Cameras", page: camerasPage, least: "viewer" },
  { path: "reports", title: "Reports", page: reportsPage, least: "manager" },
];

const root = document.querySelector<HTMLDivElement>("#app");
if (!root) throw new Error("index.html has no #app");
let stop: (() => void) | null = null;
let context: Context | null = null;

function parseHash(): { path: string; params: URLSearchParams } {
  const [path = "", search = ""] = window.location.hash.replace(/^#\/?/, "").split("?");
  return { path, params: new URLSearchParams(search) };
}

function navigate(hash: string): void {
  if (window.location.hash === hash) void render();
  else window.location.hash = hash;
}

function showLogin(): void {
  stop?.();
  stop = null;
  context = null;
  if (!root) return;
  clear(root);
  root.append(
    loginPage(async (me) => {
      const site = await api.site();
      context = { me, site, navigate };
      const { path } = parseHash();
      navigate(path && path !== "login" ? window.location.hash : "#/map");
      await render();
    }),
  );
}

function shell(ctx: Context, current: Route): { main: HTMLElement; frame: HTMLElement } {
  const links = ROUTES.filter((route) => atLeast(ctx.me.role, route.least)).map((route) =>
    h(
      "a",
      {
        href: `#/${route.path}`,
        class: route === current ? "active" : "",
        "data-nav": route.path,
      },
      route.title,
    ),
  );
  const main = h("main", { class: `page page-${current.path}` });
  const signOut = h("button", { type: "button", class: "quiet", "data-testid": "sign-out" }, "Sign out");
  signOut.addEventListener("click", () => {
    void api.signOut().finally(showLogin);
  });
  const frame = h(
    "div",
    { class: "frame" },
    h(
      "header",
      { class: "topbar" },
      h("span", { class: "brand" }, "forgetrace"),
      h("span", { class: "site-name" }, ctx.site.name),
      h("nav", {}, ...links),
      h(
        "span",
        { class: "who", "data-testid": "who" },
        `${ctx.me.username} (${ctx.me.role})`,
      ),
      signOut,
    ),
    main,
  );
  return { main, frame };
}

async function render(): Promise<void> {
  if (!root) return;
  if (context === null) {
    const me = await api.whoAmI();
    if (me === null) {
      showLogin();
      return;
    }
    context = { me, site: await api.site(), navigate };
  }
  const { path, params } = parseHash();
  const route = ROUTES.find((candidate) => candidate.path === path);
  if (!route || !atLeast(context.me.role, route.least)) {
    navigate("#/map");
    return;
  }
  stop?.();
  const { main, frame } = shell(context, route);
  clear(root);
  root.append(frame);
  document.title = `${route.title} · forgetrace`;
  if (route.path === "replay" && !params.has("mode")) params.set("mode", "replay");
  stop = route.page(context, main, params);
}

whenSignedOut(showLogin);
window.addEventListener("hashchange", () => {
  void render();
});
void render();
