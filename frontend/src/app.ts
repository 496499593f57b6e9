// What every page gets: who is signed in and the site, plus a way to show a notice.
import type { SignedIn, SiteView } from "./api/client";

export interface Context {
  me: SignedIn;
  site: SiteView;
  navigate(hash: string): void;
}

/** A page draws itself into ``root`` and returns what stops it (streams, timers). */
export type Page = (context: Context, root: HTMLElement, params: URLSearchParams) => () => void;
