// The range picker the analytics pages share: from / to (local time), last 8 h by default.
import { h } from "../dom";
import { localInput } from "../format";

export interface RangePicker {
  element: HTMLElement;
  since(): string;
  /** Null while "To" is as the page set it: up to now, the server's default. */
  until(): string | null;
}

/** The range's end for a request: null (up to now) unless the user chose one. The field shows
 * minutes, so sending it as shown would leave out what happened since that minute began. */
export function chosenUntil(to: HTMLInputElement): string | null {
  return to.dataset["chosen"] === "yes" && to.value ? new Date(to.value).toISOString() : null;
}

export function untilInput(end: Date, attrs: Record<string, string> = {}): HTMLInputElement {
  const to = h("input", { type: "datetime-local", value: localInput(end), "aria-label": "to", ...attrs });
  to.addEventListener("change", () => {
    to.dataset["chosen"] = "yes";
  });
  return to;
}

export function rangePicker(onChange: () => void, hours = 8): RangePicker {
  const end = new Date();
  const from = h("input", { type: "datetime-local", value: localInput(new Date(end.getTime() - hours * 3_600_000)), "aria-label": "from" });
  const to = untilInput(end);
  from.addEventListener("change", onChange);
  to.addEventListener("change", onChange);
  return {
    element: h("div", { class: "range" }, h("label", {}, "From", from), h("label", {}, "To", to)),
    since: () => new Date(from.value).toISOString(),
    until: () => chosenUntil(to),
  };
}
