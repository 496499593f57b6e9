// How times, durations and lengths read on screen: millimetres become metres, seconds become
// "1 h 05 min", instants are shown in the browser's local time.

export function metres(mm: number | null | undefined, digits = 1): string {
  if (mm === null || mm === undefined) return "–";
  return `${(mm / 1000).toFixed(digits)} m`;
}

export function duration(seconds: number | null | undefined): string {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return "–";
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s} s`;
  const minutes = Math.floor(s / 60);
  if (minutes < 60) return `${minutes} min`;
  const hours = Math.floor(minutes / 60);
  return `${hours} h ${String(minutes % 60).padStart(2, "0")} min`;
}

export function clock(iso: string | null | undefined): string {
  if (!iso) return "–";
  const moment = new Date(iso);
  return moment.toLocaleTimeString(undefined, { hour12: false });
}

export function dateTime(iso: string | null | undefined): string {
  if (!iso) return "–";
  const moment = new Date(iso);
  return `${moment.toLocaleDateString()} ${moment.toLocaleTimeString(undefined, { hour12: false })}`;
}

/** A Date as the value of an `<input type="datetime-local">` (local time, minutes). */
export function localInput(moment: Date): string {
  const pad = (n: number): string => String(n).padStart(2, "0");
  return (
    `${moment.getFullYear()}-${pad(moment.getMonth() + 1)}-${pad(moment.getDate())}` +
    `T${pad(moment.getHours())}:${pad(moment.getMinutes())}`
  );
}

export function percent(fraction: number): string {
  return `${(fraction * 100).toFixed(0)} %`;
}
