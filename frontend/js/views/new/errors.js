// Validation messages next to their field (config fields and sweep grid inputs).

export function clearErrors(form, formError) {
  for (const f of form.querySelectorAll(".field.has-error")) f.classList.remove("has-error");
  for (const e of form.querySelectorAll(".field-error")) e.textContent = "";
  for (const i of form.querySelectorAll("[aria-invalid]")) i.removeAttribute("aria-invalid");
  formError.hidden = true;
  formError.textContent = "";
}

function showFieldError(form, name, msg, { grid = false } = {}) {
  const box = grid
    ? form.querySelector(`[data-grid="${name}"]`)
    : form.querySelector(`.field[data-name="${name}"]`);
  if (!box) return null;
  box.classList.add("has-error");
  box.querySelector(".field-error").textContent = msg;
  for (const i of box.querySelectorAll("input, select")) i.setAttribute("aria-invalid", "true");
  const det = box.closest("details");
  if (det) det.open = true;
  return box;
}

/**
 * Show `fieldErrors` ({field: msg}, `grid.<field>` for grid entries); in sweep mode an
 * error on a field the grid sets goes to the grid input. Returns {first, shown}.
 */
export function applyErrors(form, fieldErrors, { sweep = false, grid = null } = {}) {
  let first = null;
  const shown = [];
  for (const [key, msg] of Object.entries(fieldErrors)) {
    if (key.startsWith("grid.")) continue;
    const fromGrid = (grid && grid[key] !== undefined) || fieldErrors[`grid.${key}`] !== undefined;
    const inGrid = sweep && fromGrid && !!form.querySelector(`[data-grid="${key}"]`);
    const box = showFieldError(form, key, msg, { grid: inGrid });
    if (box) {
      shown.push(key);
      if (!first) first = box;
    }
  }
  return { first, shown };
}

/** Clear a field's message as soon as it is edited. */
export function clearOnInput(e) {
  const box = e.target.closest(".field");
  if (!box?.classList.contains("has-error")) return;
  box.classList.remove("has-error");
  box.querySelector(".field-error").textContent = "";
  e.target.removeAttribute("aria-invalid");
}
