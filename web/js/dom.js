// The page's elements, its panels and its status line.

export const $ = (id) => document.getElementById(id);

export function say(text, isError = false) {
  const status = $("status");
  status.textContent = text;
  status.classList.toggle("error", isError);
}

// The fold-out panels by name ("screen", "q", ...): a closed panel is not drawn.
export const panels = Object.fromEntries([...document.querySelectorAll("details.panel")].map((d) => [d.id.replace("panel-", ""), d]));
export const isOpen = (panel) => panels[panel].open;

export const ACTION_COLOURS = ["#7a869a", "#2b7bd6", "#d6552b"];
