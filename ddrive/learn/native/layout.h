/* The layout of a struct that C shares with Python, for Python to check when it loads the
   library (ddrive.learn.native.structs.check_layout).

   A shared struct is written once, as a list of its fields: a macro FIELDS(X) that calls
   X(type, name) for each field in order. DECLARE_FIELD makes the struct's members from it and
   DEFINE_LAYOUT a table of each field's name, offset and size, which the library exports; the
   two cannot drift apart, and Python compares the table with its ctypes declaration. */

#ifndef DDRIVE_LAYOUT_H
#define DDRIVE_LAYOUT_H

#include <stddef.h>

typedef struct {
    const char *name;
    long offset, size; /* in bytes */
} FieldLayout;

#define DECLARE_FIELD(type, name) type name;

/* One entry of the table of struct S (defined as LAYOUT_ENTRY_S by DEFINE_LAYOUT's caller). */
#define FIELD_LAYOUT(S, name) {#name, (long)offsetof(S, name), (long)sizeof(((S *)0)->name)},

/* int function(const FieldLayout **fields, long *size): points *fields at the table of struct
   S's fields (ENTRY, a macro X(type, name) that expands to FIELD_LAYOUT(S, name), applied to
   the list FIELDS), writes sizeof(S) to *size and returns the number of fields. */
#define DEFINE_LAYOUT(function, S, FIELDS, ENTRY)                                  \
    static const FieldLayout function##_table[] = {FIELDS(ENTRY)};                 \
    int function(const FieldLayout **fields, long *size) {                         \
        *fields = function##_table;                                                \
        *size = (long)sizeof(S);                                                   \
        return (int)(sizeof function##_table / sizeof function##_table[0]);        \
    }

#endif
