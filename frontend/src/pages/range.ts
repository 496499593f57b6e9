// The range picker the analytics pages share: from / to (local time), last 8 h by default.
import { h } from "../dom";
import { localInput } from "../format";

export interface RangePicker {
  element: HTMLElement;
  since(): string;
  until(): string;
}

export function rangePicker(onChange: () => void, hours = 8): RangePicker {
  const end = new Date();
  const from = h("input", { type: "datetime-local", value: localInput(new Date(end.getTime() - hours * 3_600_000)), "aria-label": "from" });
  const to = h("input", { type: "datetime-local", value: localInput(end), "aria-label": "to" });
  from.addEventListener("change", onChange);
  to.addEventListener("change", onChange);
  return {
    element: h("div", { class: "range" }, h("label", {}, "From", from), h("label", {}, "To", to)),
    since: () => new Date(from.value).toISOString(),
    until: () => new Date(to.value).toISOString(),
  };
}
