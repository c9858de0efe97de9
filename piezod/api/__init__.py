"""The REST API (FastAPI): ``app.create_app`` builds it; ``routes/`` holds one router per area,
``schemas`` the response documents, ``views`` how records become them, ``errors`` the only place
where errors get HTTP status codes, ``middleware`` request timing and the body limit."""
